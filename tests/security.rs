//! TLS, mutual TLS and bearer tokens against a real server, with certificates made in the
//! test (rcgen): the right clients get through, the others are refused with the right
//! status; health stays open for probes.

mod common;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use common::*;
use multigrasp::config::Config;
use multigrasp_api::v1 as pb;
use multigrasp_api::v1::grasp_planner_client::GraspPlannerClient;
use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, DnType, IsCa, KeyPair};
use tonic::Code;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::{HealthCheckRequest, health_check_response::ServingStatus};

const PLANNER: &str = "multigrasp.v1.GraspPlanner";
const PLAN_TOKEN: &str = "plan-0123456789abcdef";
const INFO_TOKEN: &str = "info-0123456789abcdef";

/// PEM files of one test PKI: a CA, a server certificate for `localhost`/127.0.0.1, a
/// client certificate from the same CA, and a second, unrelated CA with its own client.
struct Pki {
    dir: tempfile::TempDir,
    ca: String,
    other_ca: String,
    client: (String, String),
    stranger: (String, String),
}

impl Pki {
    fn new() -> Pki {
        let ca = make_ca("multigrasp test CA");
        let other_ca = make_ca("some other CA");
        let dir = tempfile::tempdir().expect("tempdir");
        let (cert, key) = leaf(&ca, vec!["localhost".into(), "127.0.0.1".into()]);
        std::fs::write(dir.path().join("server.pem"), cert).unwrap();
        std::fs::write(dir.path().join("server.key"), key).unwrap();
        std::fs::write(dir.path().join("ca.pem"), ca.pem()).unwrap();
        Pki {
            client: leaf(&ca, vec!["cell-07".into()]),
            stranger: leaf(&other_ca, vec!["cell-99".into()]),
            ca: ca.pem(),
            other_ca: other_ca.pem(),
            dir,
        }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }
}

fn make_ca(name: &str) -> CertifiedIssuer<'static, KeyPair> {
    let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    params.distinguished_name.push(DnType::CommonName, name);
    CertifiedIssuer::self_signed(params, KeyPair::generate().unwrap()).unwrap()
}

/// A certificate and its key, PEM, signed by `ca`.
fn leaf(ca: &CertifiedIssuer<'static, KeyPair>, names: Vec<String>) -> (String, String) {
    let key = KeyPair::generate().unwrap();
    let cert = CertificateParams::new(names).unwrap().signed_by(&key, ca).unwrap();
    (cert.pem(), key.serialize_pem())
}

fn tls_config(pki: &Pki, mutual: bool) -> Config {
    let mut c = test_config();
    c.server.tls.cert = Some(pki.path("server.pem"));
    c.server.tls.key = Some(pki.path("server.key"));
    if mutual {
        c.server.tls.client_ca = Some(pki.path("ca.pem"));
    }
    c
}

/// A TLS channel trusting `ca`, presenting `identity` if given. `Err` if the handshake fails.
async fn tls_channel(addr: SocketAddr, ca: &str, identity: Option<&(String, String)>) -> Result<Channel, tonic::transport::Error> {
    multigrasp::tls::install_crypto_provider();
    let mut tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(ca)).domain_name("localhost");
    if let Some((cert, key)) = identity {
        tls = tls.identity(Identity::from_pem(cert, key));
    }
    Endpoint::from_shared(format!("https://{addr}")).unwrap().tls_config(tls)?.connect().await
}

async fn model_info(channel: Channel, token: Option<&str>) -> Result<pb::ModelInfo, tonic::Status> {
    let mut req = tonic::Request::new(pb::GetModelInfoRequest {});
    if let Some(t) = token {
        req.metadata_mut().insert("authorization", format!("Bearer {t}").parse().unwrap());
    }
    GraspPlannerClient::new(channel).get_model_info(req).await.map(tonic::Response::into_inner)
}

async fn health(channel: Channel) -> Result<i32, tonic::Status> {
    let r = HealthClient::new(channel).check(HealthCheckRequest { service: PLANNER.into() }).await?;
    Ok(r.into_inner().status)
}

/// A handshake refused either at connect or, with TLS 1.3's late client-certificate
/// check, on the first call.
async fn refused(addr: SocketAddr, ca: &str, identity: Option<&(String, String)>) -> bool {
    match tls_channel(addr, ca, identity).await {
        Err(_) => true,
        // The server has no tokens here, so any answer at all would mean the handshake was
        // accepted; the client reports the alert (CertificateRequired, UnknownCA) or a
        // broken pipe, under a code that depends on timing.
        Ok(ch) => model_info(ch, None).await.is_err(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_serves_trusting_clients_and_a_wrong_ca_is_refused() {
    let pki = Pki::new();
    let server = start_server(&tls_config(&pki, false)).await;
    let ch = tls_channel(server.addr, &pki.ca, None).await.expect("TLS handshake with the right CA");
    assert!(model_info(ch.clone(), None).await.is_ok());
    assert_eq!(health(ch).await.unwrap(), ServingStatus::Serving as i32);
    assert!(tls_channel(server.addr, &pki.other_ca, None).await.is_err(), "a client trusting another CA must not connect");
    let plain = Channel::from_shared(format!("http://{}", server.addr)).unwrap().connect().await;
    if let Ok(ch) = plain {
        assert!(model_info(ch, None).await.is_err(), "plaintext on the TLS port must fail");
    }
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutual_tls_needs_a_client_certificate_from_the_ca() {
    let pki = Pki::new();
    let server = start_server(&tls_config(&pki, true)).await;
    let ch = tls_channel(server.addr, &pki.ca, Some(&pki.client)).await.expect("mTLS handshake");
    assert!(model_info(ch, None).await.is_ok());
    assert!(refused(server.addr, &pki.ca, None).await, "no client certificate must be refused");
    assert!(refused(server.addr, &pki.ca, Some(&pki.stranger)).await, "a certificate from another CA must be refused");
    server.shutdown().await.unwrap();
}

fn write_tokens(dir: &Path) -> PathBuf {
    let path = dir.join("tokens");
    std::fs::write(&path, format!("# test tokens\ncell-07 plan {PLAN_TOKEN}\ndashboard info {INFO_TOKEN}\n")).unwrap();
    path
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tokens_gate_the_planner_and_leave_health_open() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = test_config();
    config.auth.tokens_file = Some(write_tokens(dir.path()));
    config.server.health_listen = Some(SocketAddr::from(([127, 0, 0, 1], 0)));
    let server = start_server(&config).await;
    let ch = Channel::from_shared(format!("http://{}", server.addr)).unwrap().connect().await.unwrap();

    let missing = model_info(ch.clone(), None).await.unwrap_err();
    assert_eq!(missing.code(), Code::Unauthenticated, "{missing:?}");
    assert!(missing.message().starts_with("authorization: missing"), "{}", missing.message());
    let wrong = model_info(ch.clone(), Some("wrong-0123456789abcdef")).await.unwrap_err();
    assert_eq!(wrong.code(), Code::Unauthenticated, "{wrong:?}");
    assert!(!wrong.message().contains("wrong-0123"), "the token must not be echoed: {}", wrong.message());
    let denied = model_info(ch.clone(), Some(PLAN_TOKEN)).await.unwrap_err();
    assert_eq!(denied.code(), Code::PermissionDenied, "{denied:?}");
    assert!(denied.message().contains("cell-07") && denied.message().contains("`info`"), "{}", denied.message());
    assert!(model_info(ch.clone(), Some(INFO_TOKEN)).await.is_ok());

    // Plan with the plan token works; the info token may not plan.
    let mut c = GraspPlannerClient::new(ch.clone());
    let plan = |token: &str| {
        let mut req = tonic::Request::new(cloud_request("auth", 1, &scene_points(2_000, 3)));
        req.metadata_mut().insert("authorization", format!("Bearer {token}").parse().unwrap());
        req
    };
    let events = c.plan(plan(PLAN_TOKEN)).await.expect("Plan with the plan role");
    let mut events = events.into_inner();
    while let Some(e) = events.message().await.expect("Plan events") {
        drop(e);
    }
    assert_eq!(c.plan(plan(INFO_TOKEN)).await.unwrap_err().code(), Code::PermissionDenied);
    let mut stream_req = tonic::Request::new(futures::stream::iter(vec![cloud_request("s", 0, &scene_points(500, 1))]));
    stream_req.metadata_mut().insert("authorization", format!("Bearer {INFO_TOKEN}").parse().unwrap());
    assert_eq!(c.plan_stream(stream_req).await.unwrap_err().code(), Code::PermissionDenied);

    // Probes and reflection need no token; health also answers on the plaintext port.
    assert_eq!(health(ch.clone()).await.unwrap(), ServingStatus::Serving as i32);
    {
        use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::v1::{ServerReflectionRequest, server_reflection_request::MessageRequest};
        let req = ServerReflectionRequest { host: String::new(), message_request: Some(MessageRequest::ListServices(String::new())) };
        let mut refl = ServerReflectionClient::new(ch);
        let mut answers = refl.server_reflection_info(futures::stream::iter([req])).await.expect("reflection without a token").into_inner();
        assert!(answers.message().await.expect("reflection answer").is_some());
    }
    let health_addr = server.health_addr.expect("health listener");
    let hch = Channel::from_shared(format!("http://{health_addr}")).unwrap().connect().await.unwrap();
    assert_eq!(health(hch.clone()).await.unwrap(), ServingStatus::Serving as i32);
    let not_here = model_info(hch, Some(INFO_TOKEN)).await.unwrap_err();
    assert_eq!(not_here.code(), Code::Unimplemented, "the health port serves health only: {not_here:?}");
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mutual_tls_and_tokens_together() {
    let pki = Pki::new();
    let mut config = tls_config(&pki, true);
    config.auth.tokens_file = Some(write_tokens(pki.dir.path()));
    let server = start_server(&config).await;
    let ch = tls_channel(server.addr, &pki.ca, Some(&pki.client)).await.expect("mTLS handshake");
    assert_eq!(model_info(ch.clone(), None).await.unwrap_err().code(), Code::Unauthenticated);
    assert!(model_info(ch.clone(), Some(INFO_TOKEN)).await.is_ok());
    assert_eq!(health(ch).await.unwrap(), ServingStatus::Serving as i32);
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn a_misconfigured_server_does_not_start() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = test_config();
    config.auth.tokens_file = Some(dir.path().join("absent"));
    let planner = multigrasp::planner::build_planner(&config).unwrap();
    let err = multigrasp::server::start(&config, planner).await.err().expect("must refuse to start");
    assert!(err.to_string().starts_with("auth.tokens_file: cannot read"), "{err}");

    let mut config = test_config();
    config.server.tls.cert = Some(dir.path().join("absent.pem"));
    config.server.tls.key = Some(dir.path().join("absent.key"));
    let planner = multigrasp::planner::build_planner(&config).unwrap();
    let err = multigrasp::server::start(&config, planner).await.err().expect("must refuse to start");
    assert!(err.to_string().starts_with("server.tls.cert: cannot read"), "{err}");
}

/// `multigrasp health` (the image's HEALTHCHECK) against the plaintext health port and
/// the TLS port; once the server has stopped, the same health port fails to connect.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_subcommand_probes_plaintext_and_tls_ports() {
    let pki = Pki::new();
    let mut config = tls_config(&pki, false);
    config.server.health_listen = Some(SocketAddr::from(([127, 0, 0, 1], 0)));
    let server = start_server(&config).await;
    let probe = |args: Vec<String>| async move {
        let out = tokio::process::Command::new(env!("CARGO_BIN_EXE_multigrasp"))
            .arg("health")
            .args(&args)
            .env_remove("MULTIGRASP_CONFIG")
            .output()
            .await
            .expect("run multigrasp health");
        (out.status.success(), String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr))
    };
    let health_addr = server.health_addr.expect("health listener").to_string();
    let (ok, out) = probe(vec!["--addr".into(), health_addr.clone()]).await;
    assert!(ok && out.contains("SERVING"), "{out}");
    let ca = pki.path("ca.pem").display().to_string();
    let (ok, out) = probe(vec!["--addr".into(), server.addr.to_string(), "--ca".into(), ca]).await;
    assert!(ok && out.contains("SERVING"), "{out}");
    let (ok, out) = probe(vec!["--addr".into(), server.addr.to_string(), "--timeout-ms".into(), "1000".into()]).await;
    assert!(!ok, "plaintext to the TLS port must fail: {out}");
    server.shutdown().await.unwrap();
    // The bound address that answered SERVING above, now served by nobody: the probe must
    // fail for want of a connection, not for a NOT_SERVING answer from a listener left open.
    let (ok, out) = probe(vec!["--addr".into(), health_addr.clone(), "--timeout-ms".into(), "2000".into()]).await;
    assert!(!ok, "{out}");
    assert!(out.contains(&format!("cannot connect to {health_addr}")), "{out}");
}
