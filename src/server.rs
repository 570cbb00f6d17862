//! Server assembly: the planner service behind the batcher, grpc.health.v1, reflection,
//! message limits, TLS and token authentication, an optional plaintext health port for
//! probes, and a graceful drain on shutdown.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use prost::Message as _;
use prost_types::{FileDescriptorProto, FileDescriptorSet};
use tokio::net::TcpListener;
use tokio::sync::{oneshot, watch};
use tokio::task::JoinHandle;
use tokio_stream::wrappers::TcpListenerStream;
use tonic::transport::Server;

use multigrasp_api::v1::grasp_planner_server::GraspPlannerServer;

use crate::api::{DeadlineLayer, PlannerService};
pub use crate::auth::TokenLoadError;
use crate::auth::{AuthLayer, TokenTable};
use crate::batcher::Batcher;
use crate::config::Config;
use crate::planner::Planner;
use crate::tls::{TlsError, server_tls};

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("cannot bind {addr}: {source}")]
    Bind { addr: SocketAddr, source: std::io::Error },
    #[error("cannot start the planner worker: {0}")]
    Worker(std::io::Error),
    #[error("reflection service: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    #[error("reflection service: the embedded multigrasp descriptor set does not decode: {0}")]
    Descriptor(#[from] prost::DecodeError),
    #[error("transport: {0}")]
    Transport(#[from] tonic::transport::Error),
    #[error(transparent)]
    Tls(#[from] TlsError),
    #[error("server.tls: rustls refused the certificate or key: {0}")]
    TlsSetup(tonic::transport::Error),
    #[error(transparent)]
    Tokens(#[from] TokenLoadError),
    #[error("server task failed: {0}")]
    Join(#[from] tokio::task::JoinError),
}

/// A running server; `shutdown` drains it.
pub struct ServerHandle {
    pub addr: SocketAddr,
    /// The plaintext health-only listener, when `server.health_listen` is set.
    pub health_addr: Option<SocketAddr>,
    shutdown: Option<oneshot::Sender<()>>,
    task: JoinHandle<Result<(), ServeError>>,
}

impl ServerHandle {
    /// Starts the drain and waits for the server to stop (at most the grace period).
    pub async fn shutdown(mut self) -> Result<(), ServeError> {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        (&mut self.task).await?
    }

    /// Waits for the server task without triggering shutdown.
    pub async fn wait(mut self) -> Result<(), ServeError> {
        (&mut self.task).await?
    }

    /// A trigger that starts the drain from elsewhere (a signal handler).
    pub fn take_shutdown_trigger(&mut self) -> Option<oneshot::Sender<()>> {
        self.shutdown.take()
    }
}

/// An answer tonic gives before any handler runs, rewritten to gRPC's conventions (SPEC §6):
/// an oversized request (tonic: OUT_OF_RANGE) is RESOURCE_EXHAUSTED. (An expired
/// `grpc-timeout` is answered by [`DeadlineLayer`] before tonic's own timeout layer, whose
/// CANCELLED answer no layer can rewrite.)
fn remap_transport_status<B>(mut resp: http::Response<B>) -> http::Response<B> {
    let h = resp.headers_mut();
    let message = h.get("grpc-message").and_then(|v| v.to_str().ok()).unwrap_or_default();
    let replacement = match h.get("grpc-status").and_then(|v| v.to_str().ok()) {
        Some("11") if message.contains("too%20large") || message.contains("too large") => Some("8"),
        _ => None,
    };
    if let Some(code) = replacement {
        h.insert("grpc-status", http::HeaderValue::from_static(code));
    }
    resp
}

/// Every service the planner port serves: reflection advertises exactly these (not, say,
/// `multigrasp.v1.RobotController`, whose proto shares the descriptor set but which the
/// robot-cell side serves).
pub const SERVED_SERVICES: [&str; 4] = [
    multigrasp_api::v1::grasp_planner_server::SERVICE_NAME,
    tonic_health::pb::health_server::SERVICE_NAME,
    tonic_reflection::pb::v1::server_reflection_server::SERVICE_NAME,
    tonic_reflection::pb::v1alpha::server_reflection_server::SERVICE_NAME,
];

/// The files of the encoded descriptor set `encoded` that declare one of `services`, with
/// the files they import (transitively): what reflection needs to describe those services
/// and nothing of the others.
fn descriptors_of_services(encoded: &[u8], services: &[&str]) -> Result<FileDescriptorSet, prost::DecodeError> {
    let all = FileDescriptorSet::decode(encoded)?;
    let declares_served =
        |f: &FileDescriptorProto| f.service.iter().any(|s| services.contains(&format!("{}.{}", f.package(), s.name()).as_str()));
    let mut wanted: Vec<&str> = all.file.iter().filter(|f| declares_served(f)).map(|f| f.name()).collect();
    let mut next = 0;
    while let Some(&name) = wanted.get(next) {
        if let Some(file) = all.file.iter().find(|f| f.name() == name) {
            for dep in &file.dependency {
                if !wanted.contains(&dep.as_str()) {
                    wanted.push(dep);
                }
            }
        }
        next += 1;
    }
    let file = all.file.iter().filter(|f| wanted.contains(&f.name())).cloned().collect();
    Ok(FileDescriptorSet { file })
}

/// Binds `config.server.listen` (port 0 picks a free port) and serves `planner`.
pub async fn start(config: &Config, planner: Box<dyn Planner>) -> Result<ServerHandle, ServeError> {
    // Secrets and certificates first: a misconfigured server must not bind at all.
    let tls = server_tls(&config.server.tls)?;
    let tokens = TokenTable::load(&config.auth)?;
    let addr = config.server.listen;
    let listener = TcpListener::bind(addr).await.map_err(|source| ServeError::Bind { addr, source })?;
    let local = listener.local_addr().map_err(|source| ServeError::Bind { addr, source })?;
    let batcher = Arc::new(Batcher::start(planner, config.batcher.clone()).map_err(ServeError::Worker)?);
    let info = batcher.info().clone();
    let (drain_tx, drain_rx) = watch::channel(false);
    let service = PlannerService::new(batcher.clone(), config.limits.clone(), drain_rx);

    let (health_reporter, health_service) = tonic_health::server::health_reporter();
    health_reporter.set_serving::<GraspPlannerServer<PlannerService>>().await;
    // Both reflection versions: grpcurl and grpcio's reflection client still speak v1alpha.
    let planner_files = descriptors_of_services(multigrasp_api::FILE_DESCRIPTOR_SET, &SERVED_SERVICES)?;
    let reflection_builder = || {
        SERVED_SERVICES.iter().fold(
            tonic_reflection::server::Builder::configure()
                .register_file_descriptor_set(planner_files.clone())
                .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
                // Each version describes the other too, as both are served here.
                .register_encoded_file_descriptor_set(tonic_reflection::pb::v1::FILE_DESCRIPTOR_SET)
                .register_encoded_file_descriptor_set(tonic_reflection::pb::v1alpha::FILE_DESCRIPTOR_SET),
            |builder, &name| builder.with_service_name(name),
        )
    };
    let reflection = reflection_builder().build_v1()?;
    let reflection_alpha = reflection_builder().build_v1alpha()?;
    let limit = config.limits.max_message_bytes;
    let planner_service = GraspPlannerServer::new(service).max_decoding_message_size(limit).max_encoding_message_size(limit);

    let (shutdown_tx, shutdown_rx) = oneshot::channel::<()>();
    let grace = config.server.shutdown_grace();
    let keepalive = Duration::from_millis(config.server.http2_keepalive_ms);
    let (drain_started_tx, drain_started_rx) = oneshot::channel::<()>();
    let on_shutdown = {
        let reporter = health_reporter.clone();
        let batcher = batcher.clone();
        async move {
            let _ = shutdown_rx.await;
            tracing::info!("shutdown requested: NOT_SERVING, draining in-flight frames");
            reporter.set_not_serving::<GraspPlannerServer<PlannerService>>().await;
            reporter.set_service_status("", tonic_health::ServingStatus::NotServing).await;
            batcher.start_draining();
            let _ = drain_tx.send(true);
            let _ = drain_started_tx.send(());
        }
    };
    let health_only = match config.server.health_listen {
        Some(addr) => Some(serve_health_only(addr, health_service.clone()).await?),
        None => None,
    };
    let health_addr = health_only.as_ref().map(|(a, _)| *a);

    let security = format!(
        "tls={} mtls={} tokens={}",
        tls.is_some(),
        config.server.tls.client_ca.is_some(),
        tokens.as_ref().map_or(0, TokenTable::len)
    );
    let mut builder = Server::builder();
    if let Some(tls) = tls {
        builder = builder.tls_config(tls).map_err(ServeError::TlsSetup)?;
    }
    let serve = builder
        .http2_keepalive_interval(Some(keepalive))
        .layer(tower::util::MapResponseLayer::new(remap_transport_status))
        .layer(AuthLayer::new(tokens))
        .layer(DeadlineLayer)
        .add_service(health_service)
        .add_service(reflection)
        .add_service(reflection_alpha)
        .add_service(planner_service)
        .serve_with_incoming_shutdown(TcpListenerStream::new(listener), on_shutdown);
    tracing::info!(%local, ?health_addr, planner = %info.name, %security, "serving multigrasp.v1.GraspPlanner");
    let task = tokio::spawn(serve_until_drained(serve, drain_started_rx, grace, health_only.map(|(_, h)| h), batcher));
    Ok(ServerHandle { addr: local, health_addr, shutdown: Some(shutdown_tx), task })
}

/// Binds the plaintext health-only port and serves it: the kubelet's gRPC probe speaks
/// neither TLS nor tokens. It reports what the main port's reporter says, so it turns
/// NOT_SERVING on drain too.
async fn serve_health_only<S>(
    addr: SocketAddr,
    health: S,
) -> Result<(SocketAddr, JoinHandle<Result<(), tonic::transport::Error>>), ServeError>
where
    S: tower::Service<http::Request<tonic::body::Body>, Response = http::Response<tonic::body::Body>, Error = std::convert::Infallible>
        + tonic::server::NamedService
        + Clone
        + Send
        + Sync
        + 'static,
    S::Future: Send + 'static,
{
    let listener = TcpListener::bind(addr).await.map_err(|source| ServeError::Bind { addr, source })?;
    let local = listener.local_addr().map_err(|source| ServeError::Bind { addr, source })?;
    Ok((local, tokio::spawn(Server::builder().add_service(health).serve_with_incoming(TcpListenerStream::new(listener)))))
}

/// Serves until `serve` ends, or until the grace period after the drain began is over
/// (then the remaining streams are closed); then stops the health port and joins the
/// batcher's worker, which finishes the frames still queued.
async fn serve_until_drained(
    serve: impl std::future::Future<Output = Result<(), tonic::transport::Error>> + Send + 'static,
    drain_started: oneshot::Receiver<()>,
    grace: Duration,
    health_only: Option<JoinHandle<Result<(), tonic::transport::Error>>>,
    batcher: Arc<Batcher>,
) -> Result<(), ServeError> {
    let serve = tokio::spawn(serve);
    let abort = serve.abort_handle();
    let grace_timer = async move {
        if drain_started.await.is_ok() {
            tokio::time::sleep(grace).await;
        } else {
            std::future::pending::<()>().await;
        }
    };
    let served = tokio::select! {
        r = serve => r,
        _ = grace_timer => {
            tracing::warn!(grace_ms = grace.as_millis() as u64, "grace period over: closing remaining streams");
            abort.abort();
            Ok(Ok(()))
        }
    };
    if let Some(h) = health_only {
        h.abort();
    }
    served??;
    // The last handle to the batcher joins its worker (finishing queued frames) when
    // dropped: do that off the async runtime.
    let _ = tokio::task::spawn_blocking(move || drop(batcher)).await;
    Ok(())
}

/// Resolves on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = term => {},
    }
}
