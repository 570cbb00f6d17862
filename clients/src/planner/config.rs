//! What a planner client is told: targets, deadlines, retry policy, balancing, TLS, token.
//! Every default is a named constant with its unit.

use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use super::error::ClientError;

/// Per-call (unary) and per-frame (stream) deadline, ms.
pub const DEFAULT_DEADLINE_MS: u64 = 5_000;
/// TCP + HTTP/2 (+ TLS) handshake limit per connection attempt, ms.
pub const DEFAULT_CONNECT_TIMEOUT_MS: u64 = 2_000;
/// Tries per frame or call, the first included.
pub const DEFAULT_MAX_ATTEMPTS: u32 = 5;
/// First retry delay, ms (gRPC's retry design starts in this range).
pub const DEFAULT_INITIAL_BACKOFF_MS: u64 = 50;
/// Ceiling of a retry delay, ms.
pub const DEFAULT_MAX_BACKOFF_MS: u64 = 2_000;
/// Growth of the delay per retry.
pub const DEFAULT_BACKOFF_MULTIPLIER: f64 = 2.0;
/// Relative spread of each delay, ±: desynchronises cells that failed together.
pub const DEFAULT_BACKOFF_JITTER: f64 = 0.2;
/// How often endpoints taken out of rotation are re-probed (grpc.health.v1), ms.
pub const DEFAULT_PROBE_INTERVAL_MS: u64 = 500;
/// Limit of one health probe, ms.
pub const DEFAULT_PROBE_TIMEOUT_MS: u64 = 1_000;
/// How often `dns:///` targets are re-resolved, ms (Kubernetes headless services change
/// as pods come and go).
pub const DEFAULT_DNS_REFRESH_MS: u64 = 10_000;
/// Frames of one `PlanStream` sent but not yet answered: what is resent on failover.
pub const DEFAULT_STREAM_WINDOW: usize = 8;
/// Largest message accepted or sent, bytes (maps of a 1280×720 frame fit).
pub const MAX_RESPONSE_BYTES: usize = 64 << 20;
/// HTTP/2 keep-alive ping interval, ms: finds dead peers on idle connections.
pub const DEFAULT_KEEPALIVE_MS: u64 = 10_000;
/// Service name the health probe asks about.
pub const HEALTH_SERVICE: &str = "multigrasp.v1.GraspPlanner";

/// Exponential backoff with jitter; retries only on UNAVAILABLE (and on connections lost
/// before an answer, which the client reports as UNAVAILABLE).
#[derive(Clone, Debug, PartialEq)]
pub struct RetryPolicy {
    pub max_attempts: u32,
    pub initial_backoff: Duration,
    pub max_backoff: Duration,
    pub multiplier: f64,
    /// In [0, 1): each delay is scaled by a uniform factor in [1 − jitter, 1 + jitter].
    pub jitter: f64,
}

impl Default for RetryPolicy {
    fn default() -> Self {
        RetryPolicy {
            max_attempts: DEFAULT_MAX_ATTEMPTS,
            initial_backoff: Duration::from_millis(DEFAULT_INITIAL_BACKOFF_MS),
            max_backoff: Duration::from_millis(DEFAULT_MAX_BACKOFF_MS),
            multiplier: DEFAULT_BACKOFF_MULTIPLIER,
            jitter: DEFAULT_BACKOFF_JITTER,
        }
    }
}

impl RetryPolicy {
    /// No retries: the first UNAVAILABLE is the answer.
    pub fn none() -> Self {
        RetryPolicy { max_attempts: 1, ..RetryPolicy::default() }
    }

    fn validate(&self) -> Result<(), ClientError> {
        let bad = |field: &'static str, reason: String| Err(ClientError::Config { field, reason });
        if self.max_attempts == 0 {
            return bad("retry.max_attempts", "must be ≥ 1 (1 = no retries)".into());
        }
        if !(self.multiplier.is_finite() && self.multiplier >= 1.0) {
            return bad("retry.multiplier", format!("{} must be finite and ≥ 1", self.multiplier));
        }
        if !(self.jitter.is_finite() && (0.0..1.0).contains(&self.jitter)) {
            return bad("retry.jitter", format!("{} must lie in [0, 1)", self.jitter));
        }
        if self.initial_backoff > self.max_backoff {
            return bad("retry.initial_backoff", "must not exceed retry.max_backoff".into());
        }
        Ok(())
    }
}

/// Client-side balancing: how failed endpoints come back and how DNS is followed.
#[derive(Clone, Debug, PartialEq)]
pub struct BalancerConfig {
    pub probe_interval: Duration,
    pub probe_timeout: Duration,
    pub dns_refresh: Duration,
}

impl Default for BalancerConfig {
    fn default() -> Self {
        BalancerConfig {
            probe_interval: Duration::from_millis(DEFAULT_PROBE_INTERVAL_MS),
            probe_timeout: Duration::from_millis(DEFAULT_PROBE_TIMEOUT_MS),
            dns_refresh: Duration::from_millis(DEFAULT_DNS_REFRESH_MS),
        }
    }
}

/// TLS towards the planner (rustls). Without `ca`, the webpki roots are trusted.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TlsOptions {
    /// PEM CA bundle that signed the server certificate.
    pub ca: Option<PathBuf>,
    /// PEM client certificate and key, for mutual TLS.
    pub client_cert: Option<PathBuf>,
    pub client_key: Option<PathBuf>,
    /// Name the server certificate must carry; default the target's host name.
    pub domain: Option<String>,
}

/// A bearer token sent as `authorization: Bearer <token>`. Never printed.
#[derive(Clone, PartialEq)]
pub struct BearerToken(String);

impl BearerToken {
    pub fn new(token: impl Into<String>) -> Result<Self, ClientError> {
        let t = token.into().trim().to_string();
        if t.is_empty() {
            return Err(ClientError::Config { field: "token", reason: "is empty".into() });
        }
        // Visible ASCII only: anything else cannot travel in an HTTP/2 header.
        if !t.bytes().all(|b| b.is_ascii_graphic()) {
            return Err(ClientError::Config { field: "token", reason: "must be visible ASCII without spaces".into() });
        }
        Ok(BearerToken(t))
    }

    /// Reads a token file (a Kubernetes secret mount); surrounding whitespace is dropped.
    pub fn from_file(path: &Path) -> Result<Self, ClientError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ClientError::Config { field: "token_file", reason: format!("{}: {e}", path.display()) })?;
        BearerToken::new(text)
    }

    pub(crate) fn header_value(&self) -> String {
        format!("Bearer {}", self.0)
    }
}

impl fmt::Debug for BearerToken {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("BearerToken(<redacted>)")
    }
}

#[derive(Clone, Debug)]
pub struct ClientConfig {
    /// `http://host:port`, `https://host:port` or `dns:///host:port` (every address the
    /// name resolves to becomes an endpoint; re-resolved every `balancer.dns_refresh`).
    pub targets: Vec<String>,
    /// Per unary call, and per stream frame from its first send to its answer.
    pub deadline: Duration,
    /// Optional limit on a whole `PlanStream` (gRPC's `grpc-timeout`); none by default,
    /// since a cell's stream runs for hours.
    pub stream_deadline: Option<Duration>,
    pub connect_timeout: Duration,
    pub keepalive: Duration,
    pub retry: RetryPolicy,
    pub balancer: BalancerConfig,
    pub stream_window: usize,
    pub max_message_bytes: usize,
    pub tls: Option<TlsOptions>,
    pub token: Option<BearerToken>,
}

impl ClientConfig {
    pub fn new(targets: impl IntoIterator<Item = impl Into<String>>) -> Self {
        ClientConfig {
            targets: targets.into_iter().map(Into::into).collect(),
            deadline: Duration::from_millis(DEFAULT_DEADLINE_MS),
            stream_deadline: None,
            connect_timeout: Duration::from_millis(DEFAULT_CONNECT_TIMEOUT_MS),
            keepalive: Duration::from_millis(DEFAULT_KEEPALIVE_MS),
            retry: RetryPolicy::default(),
            balancer: BalancerConfig::default(),
            stream_window: DEFAULT_STREAM_WINDOW,
            max_message_bytes: MAX_RESPONSE_BYTES,
            tls: None,
            token: None,
        }
    }

    pub fn with_deadline(mut self, deadline: Duration) -> Self {
        self.deadline = deadline;
        self
    }

    pub(crate) fn validate(&self) -> Result<(), ClientError> {
        if self.targets.is_empty() {
            return Err(ClientError::Config { field: "targets", reason: "at least one target is needed".into() });
        }
        if self.deadline.is_zero() {
            return Err(ClientError::Config { field: "deadline", reason: "must be > 0".into() });
        }
        if self.stream_window == 0 {
            return Err(ClientError::Config { field: "stream_window", reason: "must be ≥ 1".into() });
        }
        self.retry.validate()
    }
}
