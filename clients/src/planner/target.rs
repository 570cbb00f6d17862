//! Target strings: a fixed endpoint (`http://host:port`, `https://host:port`) or a DNS name
//! whose addresses are all endpoints (`dns:///host:port`, gRPC's naming syntax; a headless
//! Kubernetes service resolves to one address per ready pod).

use std::net::SocketAddr;

use super::error::ClientError;

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Target {
    /// One endpoint; tonic connects to the URI as given.
    Fixed { uri: String },
    /// Every address of `host` is an endpoint on `port`.
    Dns { host: String, port: u16 },
}

impl Target {
    pub fn parse(s: &str) -> Result<Target, ClientError> {
        let bad = |reason: &str| ClientError::Target { target: s.to_string(), reason: reason.to_string() };
        if let Some(rest) = s.strip_prefix("dns:") {
            // `dns:///host:port`, or `dns://authority/host:port` whose authority (a DNS
            // server to ask) is not supported: the system resolver is used.
            let name = match rest.strip_prefix("///") {
                Some(n) => n,
                None if rest.starts_with("//") => return Err(bad("a DNS authority is not supported; use dns:///host:port")),
                None => rest,
            };
            let (host, port) = name.rsplit_once(':').ok_or_else(|| bad("needs host:port"))?;
            let host = host.trim_start_matches('[').trim_end_matches(']');
            if host.is_empty() {
                return Err(bad("empty host"));
            }
            let port: u16 = port.parse().map_err(|_| bad("port must be a number 1..65535"))?;
            if port == 0 {
                return Err(bad("port must be a number 1..65535"));
            }
            return Ok(Target::Dns { host: host.to_string(), port });
        }
        if s.starts_with("http://") || s.starts_with("https://") {
            return Ok(Target::Fixed { uri: s.to_string() });
        }
        Err(bad("expected http://host:port, https://host:port or dns:///host:port"))
    }

    /// Host name that a TLS server certificate is checked against by default.
    pub fn host(&self) -> Option<String> {
        match self {
            Target::Dns { host, .. } => Some(host.clone()),
            Target::Fixed { uri } => {
                let rest = uri.split_once("://").map_or(uri.as_str(), |(_, r)| r);
                let authority = rest.split('/').next().unwrap_or_default();
                let host = match authority.rsplit_once(':') {
                    Some((h, p)) if p.chars().all(|c| c.is_ascii_digit()) => h,
                    _ => authority,
                };
                Some(host.trim_start_matches('[').trim_end_matches(']').to_string()).filter(|h| !h.is_empty())
            }
        }
    }

    pub fn is_https(&self) -> bool {
        matches!(self, Target::Fixed { uri } if uri.starts_with("https://"))
    }

    /// Current endpoints: the URI itself, or one per resolved address.
    pub async fn resolve(&self, tls: bool) -> Result<Vec<String>, ClientError> {
        match self {
            Target::Fixed { uri } => Ok(vec![uri.clone()]),
            Target::Dns { host, port } => {
                let name = format!("{host}:{port}");
                let addrs: Vec<SocketAddr> = tokio::net::lookup_host(&name)
                    .await
                    .map_err(|source| ClientError::Dns { target: format!("dns:///{name}"), source })?
                    .collect();
                if addrs.is_empty() {
                    return Err(ClientError::NoAddresses { target: format!("dns:///{name}") });
                }
                let scheme = if tls { "https" } else { "http" };
                let mut uris: Vec<String> = addrs.iter().map(|a| format!("{scheme}://{a}")).collect();
                uris.sort();
                uris.dedup();
                Ok(uris)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_three_forms() {
        assert_eq!(Target::parse("http://10.0.0.1:50051").unwrap(), Target::Fixed { uri: "http://10.0.0.1:50051".into() });
        assert_eq!(
            Target::parse("dns:///planner.cell.svc.cluster.local:50051").unwrap(),
            Target::Dns { host: "planner.cell.svc.cluster.local".into(), port: 50051 }
        );
        assert_eq!(Target::parse("dns:localhost:7").unwrap(), Target::Dns { host: "localhost".into(), port: 7 });
        assert_eq!(Target::parse("dns:///[::1]:7").unwrap(), Target::Dns { host: "::1".into(), port: 7 });
        assert!(Target::parse("https://planner:443").unwrap().is_https());
    }

    #[test]
    fn refuses_what_it_cannot_follow() {
        for bad in ["planner:50051", "dns:///planner", "dns:///planner:0", "dns:///:80", "dns://8.8.8.8/planner:50051", "dns:///p:x"] {
            assert!(matches!(Target::parse(bad), Err(ClientError::Target { .. })), "{bad}");
        }
    }

    #[test]
    fn host_names_for_tls() {
        assert_eq!(Target::parse("https://planner.local:8443").unwrap().host().as_deref(), Some("planner.local"));
        assert_eq!(Target::parse("https://[::1]:8443/").unwrap().host().as_deref(), Some("::1"));
        assert_eq!(Target::parse("dns:///svc:1").unwrap().host().as_deref(), Some("svc"));
    }

    #[tokio::test]
    async fn resolves_localhost_to_loopback_endpoints() {
        let uris = Target::parse("dns:///localhost:50999").unwrap().resolve(false).await.unwrap();
        assert!(!uris.is_empty());
        assert!(uris.iter().all(|u| u.starts_with("http://") && u.ends_with(":50999")), "{uris:?}");
    }
}
