//! The binary's logs as a log collector sees them: stdout piped, so no colour codes, and
//! with `--log-format json` one JSON object per line.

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
