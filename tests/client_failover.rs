//! The planner client (`multigrasp-clients`) against real servers on loopback ports:
//! retries on UNAVAILABLE, round robin over replicas, DNS targets, deadlines, and failover
//! when a replica is drained or killed mid-run — no frame lost, stream order kept.

mod common;

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use common::*;
use futures::StreamExt;
use multigrasp_api::v1 as pb;
use multigrasp_clients::planner::pose::{BaseGrasp, from_pb, to_pb};
use multigrasp_clients::planner::{ClientConfig, PlannerClient, RetryPolicy};
use multigrasp_geometry::nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use tonic::Code;

fn fast_retries(max_attempts: u32) -> RetryPolicy {
    RetryPolicy {
        max_attempts,
        initial_backoff: Duration::from_millis(50),
        max_backoff: Duration::from_millis(400),
        ..RetryPolicy::default()
    }
}

fn config(targets: impl IntoIterator<Item = String>) -> ClientConfig {
    let mut c = ClientConfig::new(targets).with_deadline(Duration::from_secs(20));
    c.retry = fast_retries(8);
    c.balancer.probe_interval = Duration::from_millis(100);
    c
}

fn frames(tag: &str, n: u64, points: &[[f32; 3]]) -> Vec<pb::PlanRequest> {
    (0..n).map(|s| cloud_request(&format!("{tag}-{s}"), s, points)).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unavailable_is_retried_until_the_server_comes_up() {
    let addr = free_port();
    let client = PlannerClient::with_config(config([format!("http://{addr}")])).await.unwrap();
    let late = tokio::spawn(async move {
        tokio::time::sleep(Duration::from_millis(400)).await;
        let mut c = test_config();
        c.server.listen = addr;
        start_server(&c).await
    });
    let started = Instant::now();
    let plan = client.plan(cloud_request("late", 7, &scene_points(1_000, 1))).await.expect("answered after retries");
    assert_eq!((plan.frame_id.as_str(), plan.sequence), ("late", 7));
    assert!(started.elapsed() >= Duration::from_millis(300), "it had to wait for the server");
    late.await.unwrap().shutdown().await.unwrap();

    // Without retries the first UNAVAILABLE is the answer, at once.
    let mut c = config([format!("http://{}", free_port())]);
    c.retry = RetryPolicy::none();
    let client = PlannerClient::with_config(c).await.unwrap();
    let err = client.model_info().await.unwrap_err();
    assert_eq!(err.code(), Some(Code::Unavailable), "{err}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn round_robin_spreads_calls_over_three_servers() {
    let mut servers = Vec::new();
    for i in 0..3 {
        let mut c = test_config();
        // Tags each server in its ModelInfo.
        c.batcher.max_batch_size = i + 1;
        servers.push(start_server(&c).await);
    }
    let client = PlannerClient::with_config(config(servers.iter().map(|s| format!("http://{}", s.addr)))).await.unwrap();
    let mut seen = [0usize; 3];
    for _ in 0..30 {
        let info = client.model_info().await.unwrap();
        seen[info.max_batch_size as usize - 1] += 1;
    }
    assert_eq!(seen, [10, 10, 10], "strict round robin");
    // Frames are balanced the same way, and every one is answered.
    let points = scene_points(1_000, 2);
    for s in 0..6 {
        client.plan(cloud_request(&format!("rr-{s}"), s, &points)).await.unwrap();
    }
    for s in servers {
        s.shutdown().await.unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dns_targets_resolve_to_the_listening_replica() {
    let server = start_server(&test_config()).await;
    let client = PlannerClient::with_config(config([format!("dns:///localhost:{}", server.addr.port())])).await.unwrap();
    assert!(client.endpoints().iter().any(|e| e.uri == format!("http://{}", server.addr)), "{:?}", client.endpoints());
    // localhost may also resolve to ::1, where nobody listens: that endpoint is skipped.
    for _ in 0..4 {
        assert_eq!(client.model_info().await.unwrap().planner, "analytic");
    }
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_missed_deadline_is_deadline_exceeded() {
    let server = start_server(&test_config()).await;
    let mut c = config([format!("http://{}", server.addr)]);
    c.deadline = Duration::from_millis(1);
    let client = PlannerClient::with_config(c).await.unwrap();
    let err = client.plan(cloud_request("slow", 0, &scene_points(20_000, 3))).await.unwrap_err();
    assert_eq!(err.code(), Some(Code::DeadlineExceeded), "{err}");
    server.shutdown().await.unwrap();
}

/// Feeds `frames` into a stream through a small channel (as a cell would, frame by frame).
fn feed(frames: Vec<pb::PlanRequest>) -> tokio_stream::wrappers::ReceiverStream<pb::PlanRequest> {
    let (tx, rx) = tokio::sync::mpsc::channel(2);
    tokio::spawn(async move {
        for f in frames {
            if tx.send(f).await.is_err() {
                return;
            }
        }
    });
    tokio_stream::wrappers::ReceiverStream::new(rx)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_drained_replica_hands_its_stream_to_another_in_order() {
    let a = start_server(&test_config()).await;
    let b = start_server(&test_config()).await;
    let client = PlannerClient::with_config(config([format!("http://{}", a.addr), format!("http://{}", b.addr)])).await.unwrap();
    let a_uri = format!("http://{}", a.addr);
    let points = scene_points(1_000, 4);
    // The first stream opens on `a` (round robin starts at the first target).
    let mut answers = client.plan_stream(feed(frames("drain", 60, &points)));
    let mut a = Some(a);
    let mut drain = None;
    let mut got = Vec::new();
    while let Some(ans) = answers.next().await {
        got.push(ans.expect("every frame answered"));
        if got.len() == 10 {
            let server = a.take().unwrap();
            drain = Some(tokio::spawn(server.shutdown()));
        }
    }
    let seqs: Vec<u64> = got.iter().map(|p| p.sequence).collect();
    assert_eq!(seqs, (0..60).collect::<Vec<_>>(), "one answer per frame, in order");
    drain.unwrap().await.unwrap().unwrap();
    assert!(client.endpoints().iter().any(|e| e.uri == a_uri && !e.healthy), "{:?}", client.endpoints());
    b.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_killed_mid_run_loses_no_frame() {
    let addrs: Vec<SocketAddr> = (0..3).map(|_| free_port()).collect();
    let mut procs: Vec<_> = addrs.iter().map(|&a| spawn_server_process(a, &[])).collect();
    let client = PlannerClient::with_config(config(addrs.iter().map(|a| format!("http://{a}")))).await.unwrap();
    for &a in &addrs {
        wait_until_serving(a).await;
    }
    let points = scene_points(1_000, 5);
    const FRAMES: u64 = 40;
    // Three streams, one per replica, and single-frame calls balanced over all three.
    let streams: Vec<_> = (0..3)
        .map(|i| {
            let answers = client.plan_stream(feed(frames(&format!("s{i}"), FRAMES, &points)));
            tokio::spawn(answers.collect::<Vec<_>>())
        })
        .collect();
    let done = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let unary = tokio::spawn({
        let (client, points, done) = (client.clone(), points.clone(), done.clone());
        async move {
            let mut out = Vec::new();
            for s in 0..FRAMES {
                out.push(client.plan(cloud_request(&format!("u-{s}"), s, &points)).await);
                done.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
            out
        }
    });
    // Kill one replica (SIGKILL: no drain, connections reset) while frames are in flight.
    while done.load(std::sync::atomic::Ordering::Relaxed) < 5 {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    procs[1].kill().await.unwrap();
    let killed = format!("http://{}", addrs[1]);
    let all = tokio::time::timeout(Duration::from_secs(120), futures::future::join_all(streams)).await.expect("no hang");
    for (i, answers) in all.into_iter().enumerate() {
        let answers = answers.unwrap();
        let seqs: Vec<u64> = answers.iter().map(|a| a.as_ref().expect("no frame lost").sequence).collect();
        assert_eq!(seqs, (0..FRAMES).collect::<Vec<_>>(), "stream {i}: every frame once, in order");
    }
    for (s, r) in unary.await.unwrap().into_iter().enumerate() {
        assert_eq!(r.expect("no single-frame call lost").sequence, s as u64);
    }
    let endpoints = client.endpoints();
    assert!(endpoints.iter().any(|e| e.uri == killed && !e.healthy), "{endpoints:?}");
    assert_eq!(endpoints.iter().filter(|e| e.healthy).count(), 2, "{endpoints:?}");
    for p in &mut procs {
        let _ = p.kill().await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn grasps_convert_to_the_same_base_poses_the_server_computes() {
    let server = start_server(&test_config()).await;
    let client = PlannerClient::with_config(config([format!("http://{}", server.addr)])).await.unwrap();
    let camera_to_base = Isometry3::from_parts(
        Translation3::new(0.4, -0.1, 0.9),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 2.8) * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3),
    );
    let mut req = cloud_request("extrinsic", 0, &scene_points(5_000, 6));
    req.camera_to_base = Some(to_pb(&camera_to_base));
    let plan = client.plan(req).await.unwrap();
    let grasps: Vec<&pb::Grasp> = plan.parallel_grasps.iter().chain(&plan.vacuum_grasps).collect();
    assert!(!grasps.is_empty());
    for g in grasps {
        let ours = BaseGrasp::from_grasp(g, &camera_to_base).unwrap().pose;
        let theirs = from_pb(g.pose_in_base.as_ref().unwrap()).unwrap();
        assert!((ours.translation.vector - theirs.translation.vector).norm() < 1e-5);
        assert!(ours.rotation.angle_to(&theirs.rotation) < 1e-4);
    }
    server.shutdown().await.unwrap();
}
