//! A client generated from `proto/` by another gRPC implementation (Python grpcio-tools)
//! calls Plan and PlanStream, health Check and reflection (tests/python/smoke_client.py).

mod common;

use common::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn python_grpcio_client_talks_to_the_server() {
    let server = start_server(&test_config()).await;
    let script = manifest_dir().join("tests/python/run_smoke.sh");
    let addr = server.addr.to_string();
    let output = tokio::process::Command::new("bash").arg(script).arg(&addr).output().await.expect("run bash");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "python smoke test failed\nstdout:\n{stdout}\nstderr:\n{stderr}");
    assert!(stdout.contains("python smoke: OK"), "{stdout}");
    server.shutdown().await.unwrap();
}

/// The package directory at run time (`cargo test` sets it): a test binary reused from
/// another checkout through a shared target directory must not read that checkout's files.
fn manifest_dir() -> std::path::PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| env!("CARGO_MANIFEST_DIR").into(), Into::into)
}
