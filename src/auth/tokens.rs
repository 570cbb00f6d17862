//! The token table: loaded once at start-up from a file and/or an environment variable,
//! kept only as SHA-256 digests, and checked in constant time.
//!
//! Format (file and variable alike), one token per line, `#` starts a comment, and `;` also
//! separates entries so a variable can hold several on one line (so tokens cannot contain
//! `#`, `;` or whitespace: use hex or base64url, e.g. `openssl rand -hex 32`):
//!
//! ```text
//! # name     roles       token
//! cell-07    plan        9c1f0d3b2a8e4f6b7c5d
//! dashboard  info        4e8a1c7f3b9d2e6a0c5b
//! ops        plan,info   7b3e9f1a5c0d8e2b6a4f
//! ```

use std::fmt;
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};
use subtle::{Choice, ConditionallySelectable, ConstantTimeEq};

use super::{AuthError, Role};
use crate::config::{AuthConfig, ENV_PREFIX};

type TokenDigest = [u8; 32];

/// One accepted token: its name (for logs and PERMISSION_DENIED messages), its roles, and
/// the digest of its secret. The secret itself is dropped after hashing.
#[derive(Clone)]
pub struct TokenEntry {
    pub name: String,
    pub roles: Vec<Role>,
    digest: TokenDigest,
}

impl TokenEntry {
    pub fn has(&self, role: Role) -> bool {
        self.roles.contains(&role)
    }
}

impl fmt::Debug for TokenEntry {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("TokenEntry").field("name", &self.name).field("roles", &self.roles).field("digest", &"<redacted>").finish()
    }
}

/// Every accepted token.
#[derive(Clone, Debug, Default)]
pub struct TokenTable {
    entries: Vec<TokenEntry>,
}

/// Why the token table could not be loaded. Messages name the source and line, never the
/// token text.
#[derive(Debug, thiserror::Error)]
pub enum TokenLoadError {
    #[error("auth.tokens_file: cannot read {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("auth.tokens_env: environment variable {name} is not set or not UTF-8")]
    EnvMissing { name: String },
    #[error("auth.tokens_env: {name} starts with {prefix}, which is reserved for configuration keys")]
    EnvPrefix { name: String, prefix: &'static str },
    #[error("{source_name} line {line}: {reason}")]
    Line { source_name: String, line: usize, reason: String },
    #[error("{source_name} line {line}: token `{token_name}` is shorter than auth.min_token_bytes = {min}")]
    TooShort { source_name: String, line: usize, token_name: String, min: usize },
    #[error("token names must be unique and so must tokens: `{token_name}` repeats one")]
    Duplicate { token_name: String },
    #[error("authentication is on (auth.tokens_file or auth.tokens_env is set) but no token was loaded")]
    Empty,
}

impl TokenTable {
    /// Loads the sources `config` names; `Ok(None)` when authentication is off.
    pub fn load(config: &AuthConfig) -> Result<Option<TokenTable>, TokenLoadError> {
        if !config.enabled() {
            return Ok(None);
        }
        let mut table = TokenTable::default();
        if let Some(path) = &config.tokens_file {
            let text = std::fs::read_to_string(path).map_err(|source| TokenLoadError::Read { path: path.clone(), source })?;
            table.add_text(&display_source(path), &text, config.min_token_bytes)?;
        }
        if let Some(name) = &config.tokens_env {
            if name.starts_with(ENV_PREFIX) {
                return Err(TokenLoadError::EnvPrefix { name: name.clone(), prefix: ENV_PREFIX });
            }
            let text = std::env::var(name).map_err(|_| TokenLoadError::EnvMissing { name: name.clone() })?;
            table.add_text(&format!("environment variable {name}"), &text, config.min_token_bytes)?;
        }
        if table.entries.is_empty() {
            return Err(TokenLoadError::Empty);
        }
        Ok(Some(table))
    }

    /// Parses `text` (the format in the module docs) and adds its tokens.
    pub fn add_text(&mut self, source_name: &str, text: &str, min_token_bytes: usize) -> Result<(), TokenLoadError> {
        for (i, raw_line) in text.lines().enumerate() {
            let line_no = i + 1;
            let content = raw_line.split('#').next().unwrap_or_default();
            for entry in content.split(';') {
                let fields: Vec<&str> = entry.split_whitespace().collect();
                if fields.is_empty() {
                    continue;
                }
                let line_err = |reason: String| TokenLoadError::Line { source_name: source_name.to_string(), line: line_no, reason };
                let [name, roles, secret] = fields[..] else {
                    return Err(line_err(format!("expected `<name> <role,role> <token>`, found {} fields", fields.len())));
                };
                let roles = roles
                    .split(',')
                    .map(|r| {
                        Role::parse(r).ok_or_else(|| {
                            line_err(format!("token `{name}`: unknown role `{r}` (roles: {})", Role::ALL.map(Role::name).join(", ")))
                        })
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                // The header check accepts visible ASCII only: any other token could never
                // be presented (found by fuzzing: a control byte loaded silently).
                if !secret.bytes().all(|b| b.is_ascii_graphic()) {
                    return Err(line_err(format!("token `{name}`: must be visible ASCII, as the authorization header carries it")));
                }
                if secret.len() < min_token_bytes {
                    return Err(TokenLoadError::TooShort {
                        source_name: source_name.to_string(),
                        line: line_no,
                        token_name: name.to_string(),
                        min: min_token_bytes,
                    });
                }
                self.insert(TokenEntry { name: name.to_string(), roles, digest: digest(secret.as_bytes()) })?;
            }
        }
        Ok(())
    }

    fn insert(&mut self, entry: TokenEntry) -> Result<(), TokenLoadError> {
        if self.entries.iter().any(|e| e.name == entry.name || bool::from(e.digest.ct_eq(&entry.digest))) {
            return Err(TokenLoadError::Duplicate { token_name: entry.name });
        }
        self.entries.push(entry);
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// The entry whose token is `presented`. Every entry is compared, in constant time,
    /// so the answer's timing does not depend on which (or whether one) matched.
    pub fn find(&self, presented: &[u8]) -> Option<&TokenEntry> {
        let d = digest(presented);
        let mut matched = Choice::from(0);
        let mut index = 0u32;
        for (i, e) in self.entries.iter().enumerate() {
            let eq = e.digest.ct_eq(&d);
            index.conditional_assign(&(i as u32), eq);
            matched |= eq;
        }
        bool::from(matched).then(|| &self.entries[index as usize])
    }

    /// Checks an `authorization` metadata value (`Bearer <token>`).
    pub fn authenticate(&self, header: Option<&[u8]>) -> Result<&TokenEntry, AuthError> {
        let header = header.ok_or(AuthError::Missing)?;
        let token = bearer_token(header)?;
        self.find(token).ok_or(AuthError::Unknown)
    }
}

/// The token of `Bearer <token>`; the scheme is case-insensitive (RFC 6750 §2.1).
fn bearer_token(header: &[u8]) -> Result<&[u8], AuthError> {
    const SCHEME: &[u8] = b"bearer ";
    if header.len() <= SCHEME.len() || !header[..SCHEME.len()].eq_ignore_ascii_case(SCHEME) {
        return Err(AuthError::Malformed("expected `Bearer <token>`"));
    }
    let token = header[SCHEME.len()..].trim_ascii();
    if token.is_empty() {
        return Err(AuthError::Malformed("empty bearer token"));
    }
    if !token.iter().all(|b| b.is_ascii_graphic()) {
        return Err(AuthError::Malformed("the token must be visible ASCII"));
    }
    Ok(token)
}

fn digest(secret: &[u8]) -> TokenDigest {
    Sha256::digest(secret).into()
}

fn display_source(path: &Path) -> String {
    format!("auth.tokens_file {}", path.display())
}

#[cfg(test)]
mod tests {
    use super::*;

    const PLAN: &str = "plan-token-0123456789";
    const INFO: &str = "info-token-0123456789";

    fn table() -> TokenTable {
        let mut t = TokenTable::default();
        t.add_text("test", &format!("# comment\ncell plan {PLAN}\n\n dash info {INFO} # trailing\nops plan,info ops-token-0123456789"), 16)
            .unwrap();
        t
    }

    #[test]
    fn parses_names_roles_and_comments() {
        let t = table();
        assert_eq!(t.len(), 3);
        let e = t.find(PLAN.as_bytes()).unwrap();
        assert_eq!((e.name.as_str(), e.roles.as_slice()), ("cell", &[Role::Plan][..]));
        assert_eq!(t.find(b"ops-token-0123456789").unwrap().roles, vec![Role::Plan, Role::Info]);
        assert!(t.find(b"plan-token-012345678").is_none(), "a prefix is not the token");
        assert!(t.find(b"").is_none());
    }

    #[test]
    fn semicolons_separate_entries_on_one_line() {
        let mut t = TokenTable::default();
        t.add_text("env", &format!("a plan {PLAN}; b info {INFO};"), 16).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!(t.find(INFO.as_bytes()).unwrap().name, "b");
    }

    #[test]
    fn bad_lines_are_refused_without_echoing_the_token() {
        let cases = [
            ("x plan", "found 2 fields"),
            ("x admin secret-secret-secret", "unknown role `admin`"),
            ("x plan tiny", "shorter than auth.min_token_bytes = 16"),
            ("x plan secret-secret-\u{10}-secret", "must be visible ASCII"),
        ];
        for (text, want) in cases {
            let err = TokenTable::default().add_text("f", text, 16).unwrap_err().to_string();
            assert!(err.contains(want), "{text}: {err}");
            assert!(!err.contains("secret-secret") && !err.contains("tiny"), "{err}");
            assert!(err.starts_with("f line 1"), "{err}");
        }
        let dup = TokenTable::default().add_text("f", &format!("a plan {PLAN}\nb info {PLAN}"), 16).unwrap_err();
        assert!(matches!(dup, TokenLoadError::Duplicate { ref token_name } if token_name == "b"), "{dup}");
    }

    #[test]
    fn authorization_header_forms() {
        let t = table();
        assert_eq!(t.authenticate(None).unwrap_err(), AuthError::Missing);
        assert_eq!(t.authenticate(Some(format!("Bearer {PLAN}").as_bytes())).unwrap().name, "cell");
        assert_eq!(t.authenticate(Some(format!("bearer {PLAN}").as_bytes())).unwrap().name, "cell");
        assert!(matches!(t.authenticate(Some(PLAN.as_bytes())), Err(AuthError::Malformed(_))));
        assert!(matches!(t.authenticate(Some(b"Basic dXNlcjpwYXNz")), Err(AuthError::Malformed(_))));
        assert!(matches!(t.authenticate(Some(b"Bearer   ")), Err(AuthError::Malformed(_))));
        assert!(matches!(t.authenticate(Some("Bearer tök".as_bytes())), Err(AuthError::Malformed(_))));
        assert_eq!(t.authenticate(Some(b"Bearer wrong-token-0123456789")).unwrap_err(), AuthError::Unknown);
    }

    #[test]
    fn debug_output_has_no_secret_material() {
        let t = table();
        let dbg = format!("{t:?}");
        assert!(dbg.contains("cell") && dbg.contains("<redacted>"), "{dbg}");
        assert!(!dbg.contains("token-0123"), "{dbg}");
        let hex: String = digest(PLAN.as_bytes()).iter().map(|b| format!("{b}")).collect::<Vec<_>>().join(", ");
        assert!(!dbg.contains(&hex), "{dbg}");
    }

    #[test]
    fn sources_load_from_file_and_environment() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tokens");
        std::fs::write(&path, format!("cell plan {PLAN}\n")).unwrap();
        let var = "MG_TEST_TOKENS_SOURCES";
        // SAFETY: this test alone reads or writes this variable's unique name.
        unsafe { std::env::set_var(var, format!("dash info {INFO}")) };
        let config = AuthConfig { tokens_file: Some(path.clone()), tokens_env: Some(var.into()), ..AuthConfig::default() };
        let t = TokenTable::load(&config).unwrap().unwrap();
        assert_eq!(t.len(), 2);
        assert!(TokenTable::load(&AuthConfig::default()).unwrap().is_none());
        let missing = AuthConfig { tokens_env: Some("MG_TEST_TOKENS_UNSET".into()), ..AuthConfig::default() };
        assert!(matches!(TokenTable::load(&missing), Err(TokenLoadError::EnvMissing { .. })));
        let reserved = AuthConfig { tokens_env: Some("MULTIGRASP_TOKENS".into()), ..AuthConfig::default() };
        assert!(matches!(TokenTable::load(&reserved), Err(TokenLoadError::EnvPrefix { .. })));
        std::fs::write(&path, "# nothing here\n").unwrap();
        let empty = AuthConfig { tokens_file: Some(path), ..AuthConfig::default() };
        assert!(matches!(TokenTable::load(&empty), Err(TokenLoadError::Empty)));
    }
}
