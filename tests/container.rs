//! The container image of deploy/container/ for real: built by `build.sh` (a debootstrap
//! Debian base, no registry) from the binary cargo built for this test, run with rootful
//! podman and runc on a loopback port; health, one Plan through the published port, the
//! image's HEALTHCHECK, and SIGTERM draining the server to exit 0.
//!
//! Without root, podman, runc or debootstrap the test says why and passes, unless
//! MULTIGRASP_REQUIRE_CONTAINER_TEST=1 (CI) makes that a failure.

mod common;

use std::path::PathBuf;
use std::process::Output;
use std::time::{Duration, Instant};

use common::*;
use futures::StreamExt;
use multigrasp_api::v1 as pb;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

/// The server's drain must end well inside the image's `shutdown_grace_ms` (10 s): nothing is
/// in flight when the signal comes.
const DRAIN_BOUND: Duration = Duration::from_secs(10);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn image_serves_a_plan_and_drains_on_sigterm() {
    if let Some(why) = missing_prerequisite() {
        if std::env::var("MULTIGRASP_REQUIRE_CONTAINER_TEST").is_ok_and(|v| v == "1") {
            panic!("MULTIGRASP_REQUIRE_CONTAINER_TEST=1 but the container test cannot run: {why}");
        }
        eprintln!("container test skipped: {why} (MULTIGRASP_REQUIRE_CONTAINER_TEST=1 makes this a failure)");
        return;
    }
    let tag = format!("{}-{}", std::process::id(), now_nanos());
    let image = format!("localhost/multigrasp-test:{tag}");
    let name = format!("multigrasp-test-{tag}");
    let _cleanup = Cleanup { container: name.clone(), image: image.clone() };

    // The image, from the debug binary of this build (build.sh strips its debug info).
    let t = Instant::now();
    let build = run_cmd(
        tokio::process::Command::new("bash")
            .arg(manifest_dir().join("deploy/container/build.sh"))
            .arg(env!("CARGO_BIN_EXE_multigrasp"))
            .env("MULTIGRASP_IMAGE", &image),
        Duration::from_secs(600),
    )
    .await;
    assert!(build.status.success(), "build.sh failed\n{}", text(&build));
    let built_in = t.elapsed();
    eprintln!("{}", String::from_utf8_lossy(&build.stdout).trim_end());

    // The analytic planner: the learned one in a debug build is too slow for a test.
    let started = Instant::now();
    let port = start_container(&name, &image).await;
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    wait_serving(&name, addr, Duration::from_secs(60)).await;
    let serving_in = started.elapsed();

    let mut c = client(addr).await;
    let mut events = c.plan(cloud_request("container-1", 3, &scene_points(20_000, 1))).await.expect("Plan call").into_inner();
    let (mut grasps, mut summary) = (0, None);
    while let Some(ev) = events.next().await {
        let ev = ev.expect("Plan answer");
        assert_eq!((ev.frame_id.as_str(), ev.sequence), ("container-1", 3));
        match ev.event {
            Some(pb::plan_event::Event::VacuumGrasps(s)) | Some(pb::plan_event::Event::ParallelGrasps(s)) => grasps += s.grasps.len(),
            Some(pb::plan_event::Event::Summary(s)) => summary = Some(s),
            _ => {}
        }
    }
    let summary = summary.expect("a summary ends the answer");
    assert_eq!(summary.planner, "analytic");
    assert_eq!(summary.used_points, 20_000);
    assert!(grasps > 0, "no grasps for the table-top scene");
    drop(c);

    // The image's own HEALTHCHECK (`multigrasp health` on the plaintext health port, inside).
    let hc = podman(&["healthcheck", "run", &name]).await;
    assert!(hc.status.success(), "the image's HEALTHCHECK failed\n{}", text(&hc));

    let t = Instant::now();
    let kill = podman(&["kill", "--signal", "TERM", &name]).await;
    assert!(kill.status.success(), "podman kill\n{}", text(&kill));
    let wait = run_cmd(tokio::process::Command::new("podman").args(["wait", &name]), DRAIN_BOUND + Duration::from_secs(10)).await;
    let drained_in = t.elapsed();
    assert!(wait.status.success(), "podman wait\n{}", text(&wait));
    let logs = podman(&["logs", &name]).await;
    let logs = text(&logs);
    assert_eq!(String::from_utf8_lossy(&wait.stdout).trim(), "0", "exit status after SIGTERM\n{logs}");
    assert!(drained_in < DRAIN_BOUND, "drain took {drained_in:?}\n{logs}");
    let (Some(requested), Some(stopped)) = (log_time(&logs, "shutdown requested"), log_time(&logs, "INFO stopped")) else {
        panic!("no drain in the logs\n{logs}");
    };
    eprintln!(
        "container test: image built in {built_in:.1?}; SERVING {serving_in:.1?} after `podman run`; exited 0 {drained_in:.1?} after SIGTERM \
         (the server's drain {:.1} ms, its log)",
        (stopped - requested) * 1e3
    );
}

/// Why the test cannot run here, if it cannot.
fn missing_prerequisite() -> Option<String> {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let euid = status.lines().find_map(|l| l.strip_prefix("Uid:")).and_then(|ids| ids.split_whitespace().nth(1));
    if euid != Some("0") {
        return Some("not root (rootful podman and debootstrap need it)".into());
    }
    let missing: Vec<&str> = ["podman", "runc", "debootstrap"].into_iter().filter(|tool| !on_path(tool)).collect();
    if !missing.is_empty() {
        return Some(format!("{} not installed (apt-get install podman runc debootstrap)", missing.join(", ")));
    }
    None
}

fn on_path(tool: &str) -> bool {
    let path = std::env::var_os("PATH").unwrap_or_default();
    std::env::split_paths(&path).chain(["/usr/sbin".into(), "/sbin".into()]).any(|dir| dir.join(tool).is_file())
}

/// Runs the container on a free loopback port (picked, then bound by podman: another picked
/// port if that one was taken meanwhile) and returns the port.
async fn start_container(name: &str, image: &str) -> u16 {
    let mut last = String::new();
    for _ in 0..3 {
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let publish = format!("127.0.0.1:{port}:50051");
        let mut args = vec!["--runtime", "runc", "run", "--detach", "--name", name, "--publish", &publish];
        let limits = podman_limits();
        args.extend(limits.iter().map(String::as_str));
        args.extend([image, "serve", "--planner", "analytic"]);
        let out = podman(&args).await;
        if out.status.success() {
            return port;
        }
        last = text(&out);
        let _ = podman(&["rm", "--force", name]).await;
    }
    panic!("podman run failed\n{last}");
}

/// `--ulimit` flags for the host's hard limits, nproc at most kernel.pid_max: podman's
/// defaults exceed what a sandboxed host allows (as in build.sh).
fn podman_limits() -> Vec<String> {
    let limits = std::fs::read_to_string("/proc/self/limits").unwrap_or_default();
    let hard =
        |name: &str| -> Option<u64> { limits.lines().find(|l| l.starts_with(name))?[name.len()..].split_whitespace().nth(1)?.parse().ok() };
    let pid_max: Option<u64> = std::fs::read_to_string("/proc/sys/kernel/pid_max").ok().and_then(|s| s.trim().parse().ok());
    let nproc = match (hard("Max processes"), pid_max) {
        (Some(n), Some(p)) => Some(n.min(p)),
        (n, p) => n.or(p),
    };
    let mut flags = Vec::new();
    for (kind, value) in [("nofile", hard("Max open files")), ("nproc", nproc)] {
        if let Some(v) = value {
            flags.extend(["--ulimit".to_string(), format!("{kind}={v}:{v}")]);
        }
    }
    flags
}

/// Waits until the published port answers grpc.health.v1 SERVING for the planner.
async fn wait_serving(name: &str, addr: std::net::SocketAddr, within: Duration) {
    let deadline = Instant::now() + within;
    let mut last = String::from("no answer yet");
    while Instant::now() < deadline {
        let endpoint = tonic::transport::Channel::from_shared(format!("http://{addr}")).unwrap();
        if let Ok(channel) = endpoint.connect_timeout(Duration::from_secs(2)).timeout(Duration::from_secs(2)).connect().await {
            match HealthClient::new(channel).check(HealthCheckRequest { service: "multigrasp.v1.GraspPlanner".into() }).await {
                Ok(r) if r.get_ref().status == ServingStatus::Serving as i32 => return,
                Ok(r) => last = format!("status {}", r.get_ref().status),
                Err(e) => last = format!("{e}"),
            }
        }
        let running = podman(&["inspect", "--format", "{{.State.Running}}", name]).await;
        if String::from_utf8_lossy(&running.stdout).trim() != "true" {
            panic!("the container stopped before serving\n{}", text(&podman(&["logs", name]).await));
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    panic!("not SERVING on {addr} within {within:?} ({last})\n{}", text(&podman(&["logs", name]).await));
}

/// The time of day, in seconds, of the first log line containing `what` (lines start with an
/// RFC 3339 UTC timestamp: `2026-12-21T06:07:55.547060Z  INFO …`).
fn log_time(logs: &str, what: &str) -> Option<f64> {
    let line = logs.lines().find(|l| l.contains(what))?;
    let time = line.split_whitespace().next()?.split_once('T')?.1.strip_suffix('Z')?;
    let mut parts = time.split(':').map(|p| p.parse::<f64>().ok());
    Some(parts.next()?? * 3600.0 + parts.next()?? * 60.0 + parts.next()??)
}

async fn podman(args: &[&str]) -> Output {
    run_cmd(tokio::process::Command::new("podman").args(args), Duration::from_secs(60)).await
}

async fn run_cmd(cmd: &mut tokio::process::Command, within: Duration) -> Output {
    let what = format!("{:?}", cmd.as_std());
    match tokio::time::timeout(within, cmd.kill_on_drop(true).output()).await {
        Ok(out) => out.unwrap_or_else(|e| panic!("{what}: {e}")),
        Err(_) => panic!("{what} took more than {within:?}"),
    }
}

fn text(out: &Output) -> String {
    format!("{}\nstdout:\n{}\nstderr:\n{}", out.status, String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

fn now_nanos() -> u128 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos())
}

/// Removes the container and the test's image (the cached base stays), also when the test fails.
struct Cleanup {
    container: String,
    image: String,
}

impl Drop for Cleanup {
    fn drop(&mut self) {
        let quiet = |args: &[&str]| {
            let _ = std::process::Command::new("podman").args(args).output();
        };
        quiet(&["rm", "--force", "--time", "0", &self.container]);
        quiet(&["rmi", "--force", &self.image]);
    }
}

/// The package directory at run time (`cargo test` sets it): a test binary reused from
/// another checkout through a shared target directory must not read that checkout's files.
fn manifest_dir() -> PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| env!("CARGO_MANIFEST_DIR").into(), Into::into)
}
