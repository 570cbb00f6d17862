//! `multigrasp health`: a grpc.health.v1 Check against a running server, for the
//! container's HEALTHCHECK and for operators (so the image needs no grpc_health_probe).

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr, SocketAddr};
use std::path::PathBuf;
use std::time::Duration;

use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity};
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

use crate::config::Config;

/// Where and how to probe.
#[derive(Clone, Debug)]
pub struct ProbeTarget {
    pub addr: SocketAddr,
    pub tls: Option<ProbeTls>,
}

/// TLS of a probe to the main port (PEM files).
#[derive(Clone, Debug)]
pub struct ProbeTls {
    pub ca: PathBuf,
    /// Name the server certificate must carry; default `localhost`.
    pub domain: String,
    /// Client certificate and key, for a port with mutual TLS.
    pub identity: Option<(PathBuf, PathBuf)>,
}

#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    #[error("the gRPC port {0} uses TLS (server.tls): pass --ca, or probe server.health_listen")]
    NeedsTls(SocketAddr),
    #[error("cannot read {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("cannot connect to {addr}: {source}")]
    Connect { addr: SocketAddr, source: tonic::transport::Error },
    #[error("health check of `{service}` at {addr} failed: {status}")]
    Rpc { addr: SocketAddr, service: String, status: tonic::Status },
    #[error("no answer from {addr} within {timeout_ms} ms")]
    Timeout { addr: SocketAddr, timeout_ms: u128 },
}

/// The address a probe on this machine uses for a listen address: a wildcard bind is
/// reached on loopback.
pub fn local_address(listen: SocketAddr) -> SocketAddr {
    let ip = match listen.ip() {
        IpAddr::V4(ip) if ip.is_unspecified() => IpAddr::V4(Ipv4Addr::LOCALHOST),
        IpAddr::V6(ip) if ip.is_unspecified() => IpAddr::V6(Ipv6Addr::LOCALHOST),
        ip => ip,
    };
    SocketAddr::new(ip, listen.port())
}

/// The configured server's probe target: the plaintext health port if there is one,
/// else the gRPC port (which then needs `tls` if the server uses TLS).
pub fn target_from_config(config: &Config, tls: Option<ProbeTls>) -> Result<ProbeTarget, ProbeError> {
    if let (Some(health), None) = (config.server.health_listen, &tls) {
        return Ok(ProbeTarget { addr: local_address(health), tls: None });
    }
    let addr = local_address(config.server.listen);
    if config.server.tls.enabled() && tls.is_none() {
        return Err(ProbeError::NeedsTls(addr));
    }
    Ok(ProbeTarget { addr, tls })
}

/// The serving status of `service` ("" = the whole server) at `target`.
pub async fn check(target: &ProbeTarget, service: &str, timeout: Duration) -> Result<ServingStatus, ProbeError> {
    let addr = target.addr;
    let work = async {
        let scheme = if target.tls.is_some() { "https" } else { "http" };
        let endpoint = Endpoint::from_shared(format!("{scheme}://{addr}"))
            .map_err(|source| ProbeError::Connect { addr, source })?
            .connect_timeout(timeout);
        let endpoint = match &target.tls {
            Some(tls) => endpoint.tls_config(client_tls(tls)?).map_err(|source| ProbeError::Connect { addr, source })?,
            None => endpoint,
        };
        let channel = endpoint.connect().await.map_err(|source| ProbeError::Connect { addr, source })?;
        let answer = HealthClient::new(channel)
            .check(HealthCheckRequest { service: service.to_string() })
            .await
            .map_err(|status| ProbeError::Rpc { addr, service: service.to_string(), status })?;
        Ok(ServingStatus::try_from(answer.into_inner().status).unwrap_or(ServingStatus::Unknown))
    };
    tokio::time::timeout(timeout, work).await.map_err(|_| ProbeError::Timeout { addr, timeout_ms: timeout.as_millis() })?
}

fn client_tls(tls: &ProbeTls) -> Result<ClientTlsConfig, ProbeError> {
    crate::tls::install_crypto_provider();
    let read = |path: &PathBuf| std::fs::read(path).map_err(|source| ProbeError::Read { path: path.clone(), source });
    let mut config = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(read(&tls.ca)?)).domain_name(tls.domain.clone());
    if let Some((cert, key)) = &tls.identity {
        config = config.identity(Identity::from_pem(read(cert)?, read(key)?));
    }
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wildcard_binds_are_probed_on_loopback() {
        assert_eq!(local_address("0.0.0.0:50051".parse().unwrap()), "127.0.0.1:50051".parse().unwrap());
        assert_eq!(local_address("[::]:8081".parse().unwrap()), "[::1]:8081".parse().unwrap());
        assert_eq!(local_address("10.1.2.3:1".parse().unwrap()), "10.1.2.3:1".parse().unwrap());
    }

    #[test]
    fn the_health_port_is_preferred_and_tls_is_not_guessed() {
        let mut c = Config::default();
        assert_eq!(target_from_config(&c, None).unwrap().addr, "127.0.0.1:50051".parse().unwrap());
        c.server.tls.cert = Some("/x".into());
        assert!(matches!(target_from_config(&c, None), Err(ProbeError::NeedsTls(_))));
        c.server.health_listen = Some("0.0.0.0:8081".parse().unwrap());
        let t = target_from_config(&c, None).unwrap();
        assert_eq!((t.addr, t.tls.is_none()), ("127.0.0.1:8081".parse().unwrap(), true));
    }
}
