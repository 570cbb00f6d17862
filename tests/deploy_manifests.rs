//! deploy/ is valid: every Kubernetes manifest against the Kubernetes schemas, YAML lint,
//! the dashboard's metric names, the Dockerfile's essentials (deploy/validate.sh, in a
//! Python venv from PyPI made once under /var/tmp), and the TOML that the image and the
//! ConfigMap carry is accepted by the server's own `Config` (unknown keys are refused).

use multigrasp::config::Config;

#[test]
fn deploy_manifests_validate_and_carry_a_valid_config() {
    let root_dir = manifest_dir();
    let root = root_dir.as_path();
    let out = tempfile::tempdir().expect("tempdir");
    let output = std::process::Command::new("bash").arg(root.join("deploy/validate.sh")).arg(out.path()).output().expect("run bash");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "deploy/validate.sh failed\nstdout:\n{stdout}\nstderr:\n{stderr}");
    assert!(stdout.contains("manifests valid"), "{stdout}");

    let configmap = Config::load(Some(&out.path().join("configmap-multigrasp.toml"))).expect("ConfigMap TOML");
    assert!(configmap.server.tls.enabled() && configmap.auth.enabled(), "the cluster config turns on TLS and tokens");
    assert!(configmap.server.health_listen.is_some(), "probes need the plaintext health port");
    let image = Config::load(Some(&root.join("deploy/config/multigrasp.toml"))).expect("image TOML");
    assert!(image.server.health_listen.is_some(), "the HEALTHCHECK probes the health port");
    assert_eq!(image.server.shutdown_grace_ms, configmap.server.shutdown_grace_ms);
}

/// The package directory at run time (`cargo test` sets it): a test binary reused from
/// another checkout through a shared target directory must not read that checkout's files.
fn manifest_dir() -> std::path::PathBuf {
    std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| env!("CARGO_MANIFEST_DIR").into(), Into::into)
}
