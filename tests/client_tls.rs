//! The planner client's TLS, mutual TLS and bearer-token options against a planner served
//! over rustls with certificates made in the test (rcgen). The server side here is a plain
//! tonic TLS server around the real `PlannerService`, with a token check in an interceptor.

mod common;

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use common::*;
use multigrasp::api::PlannerService;
use multigrasp::batcher::Batcher;
use multigrasp::planner::build_planner;
use multigrasp_api::v1::grasp_planner_server::GraspPlannerServer;
use multigrasp_clients::planner::{BearerToken, ClientConfig, PlannerClient, RetryPolicy, TlsOptions};
use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, IsCa, KeyPair};
use tonic::transport::{Certificate, Identity, Server, ServerTlsConfig};
use tonic::{Code, Status};

const TOKEN: &str = "cell-7-secret";

struct Pki {
    ca: String,
    server: (String, String),
    client: (String, String),
    other_ca: String,
}

fn issuer() -> CertifiedIssuer<'static, KeyPair> {
    let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    CertifiedIssuer::self_signed(params, KeyPair::generate().unwrap()).unwrap()
}

fn leaf(names: &[&str], ca: &CertifiedIssuer<'static, KeyPair>) -> (String, String) {
    let key = KeyPair::generate().unwrap();
    let cert = CertificateParams::new(names.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap().signed_by(&key, &**ca).unwrap();
    (cert.pem(), key.serialize_pem())
}

fn pki() -> Pki {
    let ca = issuer();
    let other = issuer();
    Pki { ca: ca.pem(), server: leaf(&["planner.test"], &ca), client: leaf(&["cell-7"], &ca), other_ca: other.pem() }
}

async fn tls_server(pki: &Pki) -> SocketAddr {
    let config = test_config();
    let batcher = Arc::new(Batcher::start(build_planner(&config).unwrap(), config.batcher.clone()).unwrap());
    let (drain_tx, drain_rx) = tokio::sync::watch::channel(false);
    // Never drained: the server lives as long as the test.
    std::mem::forget(drain_tx);
    let svc = PlannerService::new(batcher, config.limits.clone(), drain_rx);
    let check = |req: tonic::Request<()>| match req.metadata().get("authorization").and_then(|v| v.to_str().ok()) {
        Some(v) if v == format!("Bearer {TOKEN}") => Ok(req),
        Some(_) => Err(Status::permission_denied("authorization: token not accepted")),
        None => Err(Status::unauthenticated("authorization: missing bearer token")),
    };
    let (reporter, health) = tonic_health::server::health_reporter();
    reporter.set_serving::<GraspPlannerServer<PlannerService>>().await;
    let tls =
        ServerTlsConfig::new().identity(Identity::from_pem(&pki.server.0, &pki.server.1)).client_ca_root(Certificate::from_pem(&pki.ca));
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let server = Server::builder()
        .tls_config(tls)
        .unwrap()
        .add_service(health)
        .add_service(GraspPlannerServer::with_interceptor(svc, check))
        .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener));
    tokio::spawn(server);
    addr
}

fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mtls_and_token_are_accepted_and_each_missing_piece_is_refused() {
    let pki = pki();
    let addr = tls_server(&pki).await;
    let dir = tempfile::tempdir().unwrap();
    let ca = write(dir.path(), "ca.pem", &pki.ca);
    let other_ca = write(dir.path(), "other-ca.pem", &pki.other_ca);
    let cert = write(dir.path(), "cell.pem", &pki.client.0);
    let key = write(dir.path(), "cell.key", &pki.client.1);
    let token_file = write(dir.path(), "token", &format!("{TOKEN}\n"));

    let client = |ca: &Path, mtls: bool, token: Option<BearerToken>| {
        let mut c = ClientConfig::new([format!("https://{addr}")]).with_deadline(Duration::from_secs(10));
        c.retry = RetryPolicy::none();
        c.tls = Some(TlsOptions {
            ca: Some(ca.to_path_buf()),
            client_cert: mtls.then(|| cert.clone()),
            client_key: mtls.then(|| key.clone()),
            domain: Some("planner.test".into()),
        });
        c.token = token;
        PlannerClient::with_config(c)
    };
    let token = BearerToken::from_file(&token_file).unwrap();
    assert!(!format!("{token:?}").contains(TOKEN), "the token never shows in Debug output");

    let good = client(&ca, true, Some(token.clone())).await.unwrap();
    assert_eq!(good.model_info().await.unwrap().planner, "analytic");
    let plan = good.plan(cloud_request("tls", 1, &scene_points(1_000, 8))).await.unwrap();
    assert_eq!(plan.sequence, 1);

    let code = |r: Result<multigrasp_api::v1::ModelInfo, multigrasp_clients::planner::ClientError>| r.unwrap_err().code();
    // A server certificate from another CA: the handshake fails, nothing reaches the planner.
    assert_eq!(code(client(&other_ca, true, Some(token.clone())).await.unwrap().model_info().await), Some(Code::Unavailable));
    // No client certificate: the server refuses the handshake.
    let no_cert = client(&ca, false, Some(token.clone())).await.unwrap().model_info().await;
    assert!(matches!(code(no_cert), Some(Code::Unavailable | Code::Unknown | Code::Internal)));
    // TLS fine, token missing or wrong.
    assert_eq!(code(client(&ca, true, None).await.unwrap().model_info().await), Some(Code::Unauthenticated));
    let wrong = BearerToken::new("not-the-token").unwrap();
    assert_eq!(code(client(&ca, true, Some(wrong)).await.unwrap().model_info().await), Some(Code::PermissionDenied));
}
