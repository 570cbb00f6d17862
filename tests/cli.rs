//! The binary as a user runs it: its logs as a log collector sees them (stdout piped, so no
//! colour codes; with `--log-format json` one JSON object per line), and `plan`'s pictures.

use std::net::TcpListener;

/// `serve` on a port that is already taken: it logs the metrics listener, then fails to
/// bind, so it exits at once with a log line written. Returns (success, stdout).
fn serve_on_a_taken_port(extra: &[&str]) -> (bool, String) {
    let taken = TcpListener::bind("127.0.0.1:0").expect("bind a port to occupy");
    let listen = taken.local_addr().expect("occupied address").to_string();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_multigrasp"))
        .args(extra)
        .args(["serve", "--planner", "analytic", "--metrics-listen", "127.0.0.1:0", "--listen", &listen])
        .env_remove("MULTIGRASP_CONFIG")
        .env_remove("NO_COLOR")
        .env("RUST_LOG", "info")
        .output()
        .expect("run multigrasp serve");
    drop(taken);
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into_owned())
}

#[test]
fn piped_text_logs_carry_no_colour_codes() {
    let (ok, stdout) = serve_on_a_taken_port(&[]);
    assert!(!ok, "the port is taken: {stdout}");
    assert!(stdout.contains("Prometheus metrics at /metrics"), "{stdout}");
    assert!(!stdout.contains('\u{1b}'), "ANSI escape in piped logs: {stdout:?}");
}

#[test]
fn json_logs_are_one_object_per_line() {
    let (ok, stdout) = serve_on_a_taken_port(&["--log-format", "json"]);
    assert!(!ok, "the port is taken: {stdout}");
    let lines: Vec<serde_json::Value> =
        stdout.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not a JSON line ({e}): {l:?}"))).collect();
    let metrics =
        lines.iter().find(|l| l["message"] == "Prometheus metrics at /metrics").unwrap_or_else(|| panic!("no metrics line: {stdout}"));
    assert_eq!(metrics["level"], "INFO", "{metrics}");
    // The event's fields sit at the top level, where collectors index them.
    assert!(metrics["addr"].as_str().is_some_and(|a| a.starts_with("127.0.0.1:")), "{metrics}");
    assert!(metrics["timestamp"].is_string(), "{metrics}");
}

fn multigrasp(args: &[&str]) -> String {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_multigrasp"))
        .args(args)
        .env_remove("MULTIGRASP_CONFIG")
        .output()
        .expect("run multigrasp");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "multigrasp {args:?}: {stdout}{}", String::from_utf8_lossy(&out.stderr));
    stdout
}

#[test]
fn plan_draws_a_picture_and_a_mesh_of_its_grasps() {
    let dir = std::env::temp_dir().join(format!("mg-plan-render-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let cloud = dir.join("scene.ply");
    let (png, ply) = (dir.join("plan.png"), dir.join("plan.ply"));
    let s = |p: &std::path::Path| p.to_str().expect("utf-8 path").to_owned();
    multigrasp(&["synthetic-cloud", "--output", &s(&cloud), "--points", "20000"]);
    let out = multigrasp(&[
        "plan",
        "--planner",
        "analytic",
        "--input",
        &s(&cloud),
        "--render",
        &s(&png),
        "--render-width",
        "400",
        "--export-ply",
        &s(&ply),
    ]);
    assert!(out.contains("picture of the plan"), "{out}");
    // PNG: the IHDR chunk's width and height, big-endian, at bytes 16..24.
    let bytes = std::fs::read(&png).expect("the picture");
    assert_eq!(&bytes[1..4], b"PNG");
    let width = u32::from_be_bytes(bytes[16..20].try_into().expect("4 bytes"));
    let height = u32::from_be_bytes(bytes[20..24].try_into().expect("4 bytes"));
    assert_eq!(width, 400);
    assert!(height > 50 && height < 1600, "{height}");
    // The mesh: the cloud's points and at least one gripper body (faces).
    let text = std::fs::read_to_string(&ply).expect("the mesh");
    let header = |key: &str| -> usize {
        text.lines().find_map(|l| l.strip_prefix(key)).and_then(|n| n.trim().parse().ok()).unwrap_or_else(|| panic!("no {key}"))
    };
    assert!(header("element vertex ") >= 20_000);
    assert!(header("element face ") >= 12, "no gripper in the mesh");
    std::fs::remove_dir_all(&dir).ok();
}
