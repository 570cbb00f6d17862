//! The one configuration type of the server: every tunable number with its unit.
//!
//! Sources, later ones winning: built-in defaults, an optional TOML file, then environment
//! variables `MULTIGRASP_<SECTION>__<KEY>` (e.g. `MULTIGRASP_SERVER__LISTEN=0.0.0.0:50051`,
//! `MULTIGRASP_BATCHER__MAX_BATCH_SIZE=8`).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use figment::Figment;
use figment::providers::{Env, Format, Serialized, Toml};
use serde::{Deserialize, Serialize};

use crate::planner::{AnalyticConfig, MultiGraspNetPlannerConfig};

/// Environment variable prefix for overrides.
pub const ENV_PREFIX: &str = "MULTIGRASP_";
/// Separates the segments of a key in an environment variable name (`SERVER__TLS__CERT`).
pub const ENV_SEPARATOR: &str = "__";
/// The top-level sections of [`Config`]: the first segment of every environment key.
const SECTIONS: [&str; 5] = ["server", "limits", "batcher", "planner", "auth"];

/// A `MULTIGRASP_SECTION_KEY` variable (one underscore where the key needs two) would be
/// ignored as a tool's variable and silently leave the default in force: refuse it by name.
fn refuse_misspelt_env_keys(names: impl IntoIterator<Item = String>) -> Result<(), ConfigError> {
    for name in names {
        let Some(rest) = name.strip_prefix(ENV_PREFIX) else { continue };
        if rest.contains(ENV_SEPARATOR) {
            continue;
        }
        let lower = rest.to_ascii_lowercase();
        if let Some(section) = SECTIONS.iter().find(|s| lower.strip_prefix(**s).is_some_and(|r| r.starts_with('_'))) {
            let key = &rest[section.len() + 1..];
            return Err(invalid(
                name.clone(),
                format!(
                    "looks like a key of [{section}] but has one underscore after the section; write {ENV_PREFIX}{}{ENV_SEPARATOR}{key}",
                    section.to_ascii_uppercase()
                ),
            ));
        }
    }
    Ok(())
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub server: ServerConfig,
    pub limits: Limits,
    pub batcher: BatcherConfig,
    pub planner: PlannerConfig,
    pub auth: AuthConfig,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    /// gRPC listen address.
    pub listen: SocketAddr,
    /// Prometheus metrics listen address; `metrics_enabled = false` turns it off.
    pub metrics_listen: SocketAddr,
    pub metrics_enabled: bool,
    /// After SIGTERM/SIGINT, in-flight requests get this long to finish, milliseconds.
    pub shutdown_grace_ms: u64,
    /// HTTP/2 keep-alive ping interval, milliseconds (detects dead cells behind NAT).
    pub http2_keepalive_ms: u64,
    /// A second, plaintext listener serving only grpc.health.v1, for probes that cannot
    /// speak TLS (the kubelet's native gRPC probe); unset = none.
    pub health_listen: Option<SocketAddr>,
    /// TLS on the gRPC port; off unless `cert` and `key` are set.
    pub tls: TlsConfig,
}

/// Certificate files (PEM) of the gRPC port. `client_ca` turns on mutual TLS: every client
/// must then present a certificate signed by it.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct TlsConfig {
    /// Server certificate chain, PEM.
    pub cert: Option<PathBuf>,
    /// Private key of `cert`, PEM (PKCS#8, PKCS#1 or SEC1).
    pub key: Option<PathBuf>,
    /// CA bundle that client certificates must chain to, PEM; unset = no client certificates.
    pub client_ca: Option<PathBuf>,
    /// Longest TLS handshake accepted, milliseconds (a stalled handshake holds a socket).
    pub handshake_timeout_ms: u64,
}

impl Default for TlsConfig {
    fn default() -> Self {
        TlsConfig { cert: None, key: None, client_ca: None, handshake_timeout_ms: 10_000 }
    }
}

impl TlsConfig {
    pub fn enabled(&self) -> bool {
        self.cert.is_some() || self.key.is_some() || self.client_ca.is_some()
    }

    pub fn handshake_timeout(&self) -> Duration {
        Duration::from_millis(self.handshake_timeout_ms)
    }
}

/// Bearer-token authentication of the planner RPCs (health and reflection stay open for
/// probes). Tokens are never part of the configuration itself, only where to read them:
/// one `<name> <role,role> <token>` per line (see `auth::tokens`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct AuthConfig {
    /// File of tokens (a mounted Kubernetes Secret, say); unset = not from a file.
    pub tokens_file: Option<PathBuf>,
    /// Name of an environment variable holding tokens in the same format (lines or `;`),
    /// e.g. `GRASP_PLANNER_TOKENS` (not `MULTIGRASP_*`: those are configuration keys);
    /// unset = not from the environment. Authentication is on when either source is set.
    pub tokens_env: Option<String>,
    /// Shortest token accepted, bytes: refuses guessable tokens at start-up.
    pub min_token_bytes: usize,
}

impl Default for AuthConfig {
    fn default() -> Self {
        AuthConfig { tokens_file: None, tokens_env: None, min_token_bytes: 16 }
    }
}

impl AuthConfig {
    pub fn enabled(&self) -> bool {
        self.tokens_file.is_some() || self.tokens_env.is_some()
    }
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            listen: SocketAddr::from(([127, 0, 0, 1], 50051)),
            metrics_listen: SocketAddr::from(([127, 0, 0, 1], 9464)),
            metrics_enabled: true,
            shutdown_grace_ms: 10_000,
            http2_keepalive_ms: 30_000,
            health_listen: None,
            tls: TlsConfig::default(),
        }
    }
}

impl ServerConfig {
    pub fn shutdown_grace(&self) -> Duration {
        Duration::from_millis(self.shutdown_grace_ms)
    }
}

/// Input limits, enforced before any work is queued: the API crate checks requests
/// against them.
pub use multigrasp_api::limits::Limits;

/// Dynamic batcher in front of the planner (SPEC §6).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct BatcherConfig {
    /// Frames computed together at most.
    pub max_batch_size: usize,
    /// Longest time the first frame of a batch waits for the batch to fill, microseconds.
    pub max_queue_delay_us: u64,
    /// Frames waiting at most; one more is refused with RESOURCE_EXHAUSTED at once.
    pub queue_capacity: usize,
}

impl Default for BatcherConfig {
    fn default() -> Self {
        BatcherConfig { max_batch_size: 4, max_queue_delay_us: 2_000, queue_capacity: 64 }
    }
}

impl BatcherConfig {
    pub fn max_queue_delay(&self) -> Duration {
        Duration::from_micros(self.max_queue_delay_us)
    }
}

#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize, PartialEq, Eq, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum PlannerKind {
    /// Geometric planner with no learning (PCA planarity + antipodal sampling).
    Analytic,
    /// The learned MultiGraspNet (`crates/model`): the embedded default model unless
    /// `planner.multigraspnet.weights` names another checkpoint.
    #[default]
    Multigraspnet,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct PlannerConfig {
    pub kind: PlannerKind,
    pub analytic: AnalyticConfig,
    pub multigraspnet: MultiGraspNetPlannerConfig,
}

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The sources do not parse into a configuration (unknown key, wrong type, bad file).
    #[error("configuration: {0}")]
    Parse(#[from] Box<figment::Error>),
    /// A value parses but is out of its range: the dotted key and why.
    #[error("configuration: {field}: {reason}")]
    Invalid { field: String, reason: String },
}

impl Config {
    /// The gripper dimensions of the planner `planner.kind` names.
    pub fn gripper_geometry(&self) -> multigrasp_geometry::gripper::GripperGeometry {
        match self.planner.kind {
            PlannerKind::Analytic => self.planner.analytic.postprocess.gripper,
            PlannerKind::Multigraspnet => self.planner.multigraspnet.postprocess.gripper,
        }
    }

    /// Defaults, then `file` if given, then `MULTIGRASP_*` environment variables.
    pub fn load(file: Option<&Path>) -> Result<Config, ConfigError> {
        let mut fig = Figment::from(Serialized::defaults(Config::default()));
        if let Some(path) = file {
            fig = fig.merge(Toml::file_exact(path));
        }
        refuse_misspelt_env_keys(std::env::vars_os().filter_map(|(k, _)| k.into_string().ok()))?;
        // A key names a section and a field (`SECTION__KEY`); single-segment names
        // (MULTIGRASP_CONFIG, which the CLI reads, and tools' own variables such as
        // MULTIGRASP_IMAGE) are not keys.
        fig = fig.merge(Env::prefixed(ENV_PREFIX).filter(|key| key.as_str().contains(ENV_SEPARATOR)).split(ENV_SEPARATOR));
        let config: Config = fig.extract().map_err(Box::new)?;
        config.validate()?;
        Ok(config)
    }

    /// Defaults, then the TOML `text`, without the environment: what a configuration file
    /// alone gives (the fuzz target of the file format; [`Config::load`] adds the environment).
    pub fn from_toml_str(text: &str) -> Result<Config, ConfigError> {
        let fig = Figment::from(Serialized::defaults(Config::default())).merge(Toml::string(text));
        let config: Config = fig.extract().map_err(Box::new)?;
        config.validate()?;
        Ok(config)
    }

    /// Range checks serde cannot express (so a bad value stops the server at start-up instead
    /// of silently changing its grasps).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let b = &self.batcher;
        if b.max_batch_size == 0 {
            return Err(invalid("batcher.max_batch_size".into(), "must be at least 1".into()));
        }
        if b.queue_capacity == 0 {
            return Err(invalid("batcher.queue_capacity".into(), "must be at least 1".into()));
        }
        let l = &self.limits;
        if l.max_points == 0 || l.min_points > l.max_points {
            return Err(invalid(
                "limits.min_points".into(),
                format!("must be at most limits.max_points ({}), which must be positive", l.max_points),
            ));
        }
        if l.default_max_grasps == 0 || l.default_max_grasps > l.max_grasps {
            return Err(invalid("limits.default_max_grasps".into(), format!("must be within [1, limits.max_grasps = {}]", l.max_grasps)));
        }
        if l.max_message_bytes == 0 {
            return Err(invalid("limits.max_message_bytes".into(), "must be positive".into()));
        }
        if !(l.max_coordinate_m.is_finite() && l.max_coordinate_m > 0.0) {
            return Err(invalid("limits.max_coordinate_m".into(), format!("{} must be finite and positive", l.max_coordinate_m)));
        }
        self.planner
            .analytic
            .validate(l.max_coordinate_m)
            .map_err(|(field, reason)| invalid(format!("planner.analytic.{field}"), reason))?;
        self.planner
            .analytic
            .postprocess
            .validate()
            .map_err(|(field, reason)| invalid(format!("planner.analytic.postprocess.{field}"), reason))?;
        self.planner
            .multigraspnet
            .validate(l.max_coordinate_m)
            .map_err(|(field, reason)| invalid(format!("planner.multigraspnet.{field}"), reason))?;
        self.planner
            .multigraspnet
            .postprocess
            .validate()
            .map_err(|(field, reason)| invalid(format!("planner.multigraspnet.postprocess.{field}"), reason))
    }
}

fn invalid(field: String, reason: String) -> ConfigError {
    ConfigError::Invalid { field, reason }
}

#[cfg(test)]
// figment::Jail's closures return figment's own (large) error type.
#[allow(clippy::result_large_err)]
mod tests {
    use super::*;

    #[test]
    fn out_of_range_values_are_refused_by_name() {
        assert!(Config::default().validate().is_ok());
        figment::Jail::expect_with(|jail| {
            jail.set_env("MULTIGRASP_PLANNER__MULTIGRASPNET__POSTPROCESS__VACUUM_NMS_TRANSLATION_M", "-1");
            let e = Config::load(None).expect_err("a negative NMS distance");
            assert!(e.to_string().contains("planner.multigraspnet.postprocess.vacuum_nms_translation_m"), "{e}");
            jail.clear_env();
            jail.set_env("MULTIGRASP_PLANNER__ANALYTIC__POSTPROCESS__COLLISION__COLLISION_THRESHOLD", "1.5");
            let e = Config::load(None).expect_err("a threshold above 1");
            assert!(e.to_string().contains("planner.analytic.postprocess.collision.collision_threshold"), "{e}");
            jail.clear_env();
            jail.set_env("MULTIGRASP_PLANNER__MULTIGRASPNET__POSTPROCESS__VACUUM_SEAL__LIP_SECTORS", "2");
            let e = Config::load(None).expect_err("a lip of two sectors");
            assert!(e.to_string().contains("planner.multigraspnet.postprocess.vacuum_seal.lip_sectors"), "{e}");
            jail.clear_env();
            jail.set_env("MULTIGRASP_PLANNER__ANALYTIC__POSTPROCESS__VACUUM_SEAL__LIP_INSIDE_M", "0.02");
            let e = Config::load(None).expect_err("a lip band wider than the cup");
            assert!(e.to_string().contains("planner.analytic.postprocess.vacuum_seal.lip_inside_m"), "{e}");
            jail.clear_env();
            for (key, value) in [("OBJECTNESS_THRESHOLD", "1"), ("WIDTH_MULTIPLIER", "0"), ("INSTANCES__TOLERANCE_M", "0")] {
                jail.set_env(format!("MULTIGRASP_PLANNER__MULTIGRASPNET__{key}"), value);
                let e = Config::load(None).expect_err("an out-of-range learned-planner value");
                assert!(e.to_string().contains(&format!("planner.multigraspnet.{}", key.to_ascii_lowercase().replace("__", "."))), "{e}");
                jail.clear_env();
            }
            jail.set_env("MULTIGRASP_BATCHER__MAX_BATCH_SIZE", "0");
            let e = Config::load(None).expect_err("an empty batch");
            assert!(e.to_string().contains("batcher.max_batch_size"), "{e}");
            jail.clear_env();
            jail.set_env("MULTIGRASP_LIMITS__DEFAULT_MAX_GRASPS", "2000");
            let e = Config::load(None).expect_err("a default above the maximum");
            assert!(e.to_string().contains("limits.default_max_grasps"), "{e}");
            Ok(())
        });
    }

    #[test]
    fn single_segment_variables_are_not_keys_but_misspelt_keys_are_refused() {
        figment::Jail::expect_with(|jail| {
            // Tools' own variables share the prefix; they are not configuration.
            jail.set_env("MULTIGRASP_REQUIRE_CONTAINER_TEST", "1");
            jail.set_env("MULTIGRASP_IMAGE", "multigrasp:dev");
            jail.set_env("MULTIGRASP_BATCHER__QUEUE_CAPACITY", "9");
            let c = Config::load(None).map_err(|e| e.to_string())?;
            assert_eq!(c.batcher.queue_capacity, 9);
            // One underscore after a section name is a typo of a key, not a tool's variable.
            jail.set_env("MULTIGRASP_SERVER_LISTEN", "0.0.0.0:6000");
            let e = Config::load(None).expect_err("a misspelt key");
            assert!(e.to_string().contains("MULTIGRASP_SERVER_LISTEN") && e.to_string().contains("MULTIGRASP_SERVER__LISTEN"), "{e}");
            jail.clear_env();
            // An unknown field of a section is still refused.
            jail.set_env("MULTIGRASP_SERVER__LISTN", "0.0.0.0:6000");
            assert!(Config::load(None).is_err());
            Ok(())
        });
    }

    #[test]
    fn file_and_environment_override_defaults() {
        figment::Jail::expect_with(|jail| {
            jail.create_file("mg.toml", "[batcher]\nmax_batch_size = 8\n[server]\nlisten = \"0.0.0.0:6000\"\n")?;
            jail.set_env("MULTIGRASP_BATCHER__QUEUE_CAPACITY", "7");
            jail.set_env("MULTIGRASP_CONFIG", "mg.toml");
            let c = Config::load(Some(Path::new("mg.toml"))).map_err(|e| e.to_string())?;
            assert_eq!(c.batcher.max_batch_size, 8);
            assert_eq!(c.batcher.queue_capacity, 7);
            assert_eq!(c.server.listen, "0.0.0.0:6000".parse().unwrap());
            assert_eq!(c.limits, Limits::default());
            Ok(())
        });
    }

    #[test]
    fn tls_and_auth_come_from_file_and_nested_environment_keys() {
        figment::Jail::expect_with(|jail| {
            jail.create_file("mg.toml", "[server.tls]\ncert = \"/etc/mg/tls.crt\"\n[auth]\ntokens_file = \"/etc/mg/tokens\"\n")?;
            jail.set_env("MULTIGRASP_SERVER__TLS__KEY", "/etc/mg/tls.key");
            jail.set_env("MULTIGRASP_SERVER__HEALTH_LISTEN", "0.0.0.0:8081");
            let c = Config::load(Some(Path::new("mg.toml"))).map_err(|e| e.to_string())?;
            assert_eq!(c.server.tls.cert.as_deref(), Some(Path::new("/etc/mg/tls.crt")));
            assert_eq!(c.server.tls.key.as_deref(), Some(Path::new("/etc/mg/tls.key")));
            assert!(c.server.tls.enabled() && c.server.tls.client_ca.is_none());
            assert_eq!(c.server.health_listen, Some("0.0.0.0:8081".parse().unwrap()));
            assert!(c.auth.enabled());
            assert!(!Config::default().auth.enabled() && !Config::default().server.tls.enabled());
            Ok(())
        });
    }

    #[test]
    fn unknown_keys_are_refused() {
        figment::Jail::expect_with(|jail| {
            jail.create_file("bad.toml", "[batcher]\nmax_batch = 8\n")?;
            assert!(Config::load(Some(Path::new("bad.toml"))).is_err());
            Ok(())
        });
    }

    #[test]
    fn default_decode_limit_fits_a_1280x720_cloud() {
        let l = Limits::default();
        assert!(l.max_message_bytes > 1280 * 720 * 12 + 4096);
        assert!(l.max_points as usize >= 1280 * 720);
    }
}
