//! TLS of the gRPC port (rustls through tonic): the server identity and, for mutual TLS,
//! the CA that client certificates must chain to. Files are read and their PEM checked
//! here so that a wrong path or a swapped cert/key fails at start-up with the config key.

use std::path::{Path, PathBuf};

use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tonic::transport::{Certificate, Identity, ServerTlsConfig};

use crate::config::TlsConfig;

#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error("server.tls.{key}: cannot read {path}: {source}")]
    Read { key: &'static str, path: PathBuf, source: std::io::Error },
    #[error("server.tls.{key}: {path} holds no PEM {what}")]
    NoPem { key: &'static str, path: PathBuf, what: &'static str },
    #[error("server.tls.{missing}: must be set when server.tls is used (cert and key go together)")]
    Incomplete { missing: &'static str },
}

/// tonic's TLS settings for `config`; `None` when TLS is off.
pub fn server_tls(config: &TlsConfig) -> Result<Option<ServerTlsConfig>, TlsError> {
    if !config.enabled() {
        return Ok(None);
    }
    install_crypto_provider();
    let cert_path = config.cert.as_deref().ok_or(TlsError::Incomplete { missing: "cert" })?;
    let key_path = config.key.as_deref().ok_or(TlsError::Incomplete { missing: "key" })?;
    let cert = read_certificates("cert", cert_path)?;
    let key = read("key", key_path)?;
    if PrivateKeyDer::from_pem_slice(&key).is_err() {
        return Err(TlsError::NoPem { key: "key", path: key_path.to_path_buf(), what: "private key" });
    }
    let mut tls = ServerTlsConfig::new().identity(Identity::from_pem(cert, key)).timeout(config.handshake_timeout());
    if let Some(ca_path) = &config.client_ca {
        // With a client CA, tonic requires a client certificate (client_auth_optional is
        // false by default): that is mutual TLS.
        tls = tls.client_ca_root(Certificate::from_pem(read_certificates("client_ca", ca_path)?));
    }
    Ok(Some(tls))
}

/// rustls needs one process-wide crypto provider; if more than one is compiled in (another
/// crate enabling aws-lc, say), it cannot pick by itself. An error only means one is set.
// rustls 0.23.48 deprecates the ring provider for lacking post-quantum key exchange; it is
// kept because aws-lc-rs needs a C toolchain build that the image and CI would pay for.
#[allow(deprecated)]
pub fn install_crypto_provider() {
    let _ = rustls::crypto::ring::default_provider().install_default();
}

fn read(key: &'static str, path: &Path) -> Result<Vec<u8>, TlsError> {
    std::fs::read(path).map_err(|source| TlsError::Read { key, path: path.to_path_buf(), source })
}

fn read_certificates(key: &'static str, path: &Path) -> Result<Vec<u8>, TlsError> {
    let pem = read(key, path)?;
    let certificates = CertificateDer::pem_slice_iter(&pem).filter(Result::is_ok).count();
    if certificates == 0 {
        return Err(TlsError::NoPem { key, path: path.to_path_buf(), what: "certificate" });
    }
    Ok(pem)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn off_without_files_and_errors_name_the_key() {
        assert!(server_tls(&TlsConfig::default()).unwrap().is_none());
        let only_cert = TlsConfig { cert: Some("/nonexistent/cert.pem".into()), ..TlsConfig::default() };
        assert_eq!(
            server_tls(&only_cert).unwrap_err().to_string(),
            "server.tls.key: must be set when server.tls is used (cert and key go together)"
        );
        let dir = tempfile::tempdir().unwrap();
        let junk = dir.path().join("junk.pem");
        std::fs::write(&junk, "not a certificate").unwrap();
        let both = TlsConfig { cert: Some(junk.clone()), key: Some(junk), ..TlsConfig::default() };
        let e = server_tls(&both).unwrap_err().to_string();
        assert!(e.starts_with("server.tls.cert:") && e.contains("no PEM certificate"), "{e}");
        let missing = TlsConfig { cert: Some(dir.path().join("nope.pem")), key: Some(dir.path().join("k")), ..TlsConfig::default() };
        assert!(server_tls(&missing).unwrap_err().to_string().starts_with("server.tls.cert: cannot read"));
    }
}
