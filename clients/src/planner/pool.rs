//! Client-side balancing: one HTTP/2 channel per endpoint, round robin over the healthy
//! ones. An endpoint that fails is taken out of rotation and brought back when a
//! grpc.health.v1 probe says SERVING; `dns:///` targets are re-resolved periodically.

use std::collections::BTreeSet;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, RwLock, Weak};
use std::time::Duration;

use multigrasp_api::v1::grasp_planner_client::GraspPlannerClient;
use tonic::metadata::AsciiMetadataValue;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

use super::config::{ClientConfig, HEALTH_SERVICE, TlsOptions};
use super::error::ClientError;
use super::target::Target;

/// One server replica.
pub(crate) struct Replica {
    pub uri: String,
    pub planner: GraspPlannerClient<Channel>,
    health: HealthClient<Channel>,
    healthy: AtomicBool,
    /// Index of the target it came from.
    origin: usize,
}

impl Replica {
    pub fn is_healthy(&self) -> bool {
        self.healthy.load(Ordering::Acquire)
    }
}

/// Builds channels the same way for every endpoint.
struct Connector {
    connect_timeout: Duration,
    keepalive: Duration,
    max_message_bytes: usize,
    /// TLS settings with files already read; the domain is filled per target.
    tls: Option<(ClientTlsConfig, Option<String>)>,
}

fn read_pem(what: &'static str, path: &std::path::Path) -> Result<Vec<u8>, ClientError> {
    std::fs::read(path).map_err(|e| ClientError::Tls { what, reason: format!("{}: {e}", path.display()) })
}

impl Connector {
    fn new(config: &ClientConfig, targets: &[Target]) -> Result<Self, ClientError> {
        let tls_options = match (&config.tls, targets.iter().any(Target::is_https)) {
            (Some(t), _) => Some(t.clone()),
            (None, true) => Some(TlsOptions::default()),
            (None, false) => None,
        };
        let tls = tls_options
            .map(|t| {
                let mut tls = ClientTlsConfig::new();
                tls = match &t.ca {
                    Some(ca) => tls.ca_certificate(Certificate::from_pem(read_pem("ca", ca)?)),
                    None => tls.with_webpki_roots(),
                };
                tls = match (&t.client_cert, &t.client_key) {
                    (Some(c), Some(k)) => tls.identity(Identity::from_pem(read_pem("client_cert", c)?, read_pem("client_key", k)?)),
                    (None, None) => tls,
                    _ => {
                        return Err(ClientError::Tls {
                            what: "client_cert",
                            reason: "mutual TLS needs both a client certificate and its key".into(),
                        });
                    }
                };
                Ok((tls, t.domain.clone()))
            })
            .transpose()?;
        Ok(Connector {
            connect_timeout: config.connect_timeout,
            keepalive: config.keepalive,
            max_message_bytes: config.max_message_bytes,
            tls,
        })
    }

    fn uses_tls(&self) -> bool {
        self.tls.is_some()
    }

    /// A lazily connected channel: a replica that is down now may be up at the first call.
    fn replica(&self, uri: &str, target: &Target, origin: usize) -> Result<Replica, ClientError> {
        let bad = |source| ClientError::Endpoint { endpoint: uri.to_string(), source };
        let mut ep = Endpoint::from_shared(uri.to_string())
            .map_err(bad)?
            .connect_timeout(self.connect_timeout)
            .tcp_nodelay(true)
            .http2_keep_alive_interval(self.keepalive)
            .keep_alive_while_idle(true);
        if let Some((tls, domain)) = &self.tls {
            // Addresses from DNS are IPs: the certificate is checked against the name.
            let mut tls = tls.clone();
            if let Some(d) = domain.clone().or_else(|| target.host()) {
                tls = tls.domain_name(d);
            }
            ep = ep.tls_config(tls).map_err(bad)?;
        }
        let channel = ep.connect_lazy();
        let planner = GraspPlannerClient::new(channel.clone())
            .max_decoding_message_size(self.max_message_bytes)
            .max_encoding_message_size(self.max_message_bytes);
        Ok(Replica { uri: uri.to_string(), planner, health: HealthClient::new(channel), healthy: AtomicBool::new(true), origin })
    }
}

pub(crate) struct Pool {
    replicas: RwLock<Vec<Arc<Replica>>>,
    next: AtomicUsize,
    targets: Vec<Target>,
    connector: Connector,
    auth: Option<AsciiMetadataValue>,
    probe_timeout: Duration,
}

impl Pool {
    /// Resolves every target once and starts the background prober / re-resolver.
    pub async fn start(config: &ClientConfig) -> Result<Arc<Pool>, ClientError> {
        config.validate()?;
        let targets = config.targets.iter().map(|t| Target::parse(t)).collect::<Result<Vec<_>, _>>()?;
        let connector = Connector::new(config, &targets)?;
        let mut replicas = Vec::new();
        for (i, t) in targets.iter().enumerate() {
            for uri in t.resolve(connector.uses_tls()).await? {
                replicas.push(Arc::new(connector.replica(&uri, t, i)?));
            }
        }
        let auth = config
            .token
            .as_ref()
            .map(|t| {
                let mut v = AsciiMetadataValue::try_from(t.header_value())
                    .map_err(|_| ClientError::Config { field: "token", reason: "not a valid header value".into() })?;
                // Keeps it out of HPACK tables and Debug output.
                v.set_sensitive(true);
                Ok::<_, ClientError>(v)
            })
            .transpose()?;
        let pool = Arc::new(Pool {
            replicas: RwLock::new(replicas),
            next: AtomicUsize::new(0),
            targets,
            connector,
            auth,
            probe_timeout: config.balancer.probe_timeout,
        });
        tokio::spawn(maintain(Arc::downgrade(&pool), config.balancer.probe_interval, config.balancer.dns_refresh));
        Ok(pool)
    }

    fn snapshot(&self) -> Vec<Arc<Replica>> {
        self.replicas.read().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// Next endpoint in round-robin order: a healthy one other than `avoid` if any, else a
    /// healthy one, else any (traffic then doubles as a probe).
    pub fn pick(&self, avoid: Option<&str>) -> Result<Arc<Replica>, ClientError> {
        let all = self.snapshot();
        if all.is_empty() {
            return Err(ClientError::Status(tonic::Status::unavailable("no planner endpoints (DNS returned none)")));
        }
        let start = self.next.fetch_add(1, Ordering::Relaxed);
        let order = || (0..all.len()).map(|k| &all[(start + k) % all.len()]);
        let chosen = order()
            .find(|r| r.is_healthy() && Some(r.uri.as_str()) != avoid)
            .or_else(|| order().find(|r| r.is_healthy()))
            .or_else(|| order().find(|r| Some(r.uri.as_str()) != avoid))
            .unwrap_or(&all[start % all.len()]);
        Ok(chosen.clone())
    }

    pub fn mark_failed(&self, r: &Replica) {
        if r.healthy.swap(false, Ordering::AcqRel) {
            tracing::warn!(endpoint = %r.uri, "planner endpoint out of rotation");
        }
    }

    pub fn mark_ok(&self, r: &Replica) {
        if !r.healthy.swap(true, Ordering::AcqRel) {
            tracing::info!(endpoint = %r.uri, "planner endpoint back in rotation");
        }
    }

    /// Endpoints and whether each is in rotation.
    pub fn endpoints(&self) -> Vec<(String, bool)> {
        self.snapshot().iter().map(|r| (r.uri.clone(), r.is_healthy())).collect()
    }

    /// Every endpoint's answer to a health check made now (SERVING or not).
    pub async fn probe_all(&self) -> Vec<(String, bool)> {
        let replicas = self.snapshot();
        let serving = futures::future::join_all(replicas.iter().map(|r| self.probe(r))).await;
        replicas.iter().map(|r| r.uri.clone()).zip(serving).collect()
    }

    /// A request with the bearer token and, if given, a `grpc-timeout`.
    pub fn request<T>(&self, msg: T, timeout: Option<Duration>) -> tonic::Request<T> {
        let mut req = tonic::Request::new(msg);
        if let Some(t) = timeout {
            req.set_timeout(t);
        }
        if let Some(auth) = &self.auth {
            req.metadata_mut().insert("authorization", auth.clone());
        }
        req
    }

    /// Whether `r` answers a health check with SERVING within the probe timeout.
    pub async fn probe(&self, r: &Replica) -> bool {
        let req = self.request(HealthCheckRequest { service: HEALTH_SERVICE.into() }, Some(self.probe_timeout));
        let mut health = r.health.clone();
        match tokio::time::timeout(self.probe_timeout, health.check(req)).await {
            Ok(Ok(resp)) => resp.into_inner().status == ServingStatus::Serving as i32,
            _ => false,
        }
    }

    async fn probe_unhealthy(&self) {
        let down: Vec<_> = self.snapshot().into_iter().filter(|r| !r.is_healthy()).collect();
        let results = futures::future::join_all(down.iter().map(|r| self.probe(r))).await;
        for (r, ok) in down.iter().zip(results) {
            if ok {
                self.mark_ok(r);
            }
        }
    }

    async fn refresh_dns(&self) {
        for (i, t) in self.targets.iter().enumerate() {
            if !matches!(t, Target::Dns { .. }) {
                continue;
            }
            let uris: BTreeSet<String> = match t.resolve(self.connector.uses_tls()).await {
                Ok(u) => u.into_iter().collect(),
                // Keep the last known endpoints: a resolver hiccup is not a scale-down.
                Err(e) => {
                    tracing::warn!(error = %e, "DNS re-resolution failed; keeping the known endpoints");
                    continue;
                }
            };
            let mut replicas = self.replicas.write().unwrap_or_else(|p| p.into_inner());
            let before = replicas.len();
            replicas.retain(|r| r.origin != i || uris.contains(&r.uri));
            let known: BTreeSet<String> = replicas.iter().filter(|r| r.origin == i).map(|r| r.uri.clone()).collect();
            for uri in uris.difference(&known) {
                match self.connector.replica(uri, t, i) {
                    Ok(r) => replicas.push(Arc::new(r)),
                    Err(e) => tracing::warn!(error = %e, "skipping a resolved endpoint"),
                }
            }
            if replicas.len() != before || !uris.is_subset(&known) {
                tracing::info!(endpoints = replicas.len(), "planner endpoints changed after DNS re-resolution");
            }
        }
    }
}

/// Background upkeep; ends when the last client handle is dropped.
async fn maintain(pool: Weak<Pool>, probe_every: Duration, dns_every: Duration) {
    let mut probe = tokio::time::interval(probe_every);
    let mut dns = tokio::time::interval(dns_every);
    probe.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    dns.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    dns.tick().await; // the first tick is immediate; the targets were just resolved
    loop {
        tokio::select! {
            _ = probe.tick() => {
                let Some(p) = pool.upgrade() else { return };
                p.probe_unhealthy().await;
            }
            _ = dns.tick() => {
                let Some(p) = pool.upgrade() else { return };
                p.refresh_dns().await;
            }
        }
    }
}
