//! Bearer-token authentication of the planner RPCs: a token table with roles
//! (`tokens.rs`) and the tower layer that checks every request against it (`layer.rs`).
//! Health and reflection stay open so that probes and `grpcurl list` need no secret.

mod layer;
mod tokens;

pub use layer::AuthLayer;
pub(crate) use layer::method_label;
pub use tokens::{TokenLoadError, TokenTable};

/// What a token may do. A request needs the role of its method (`access_of` in `layer.rs`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Role {
    /// `Plan` and `PlanStream`.
    Plan,
    /// `GetModelInfo`.
    Info,
}

impl Role {
    pub const ALL: [Role; 2] = [Role::Plan, Role::Info];

    pub fn name(self) -> &'static str {
        match self {
            Role::Plan => "plan",
            Role::Info => "info",
        }
    }

    pub fn parse(s: &str) -> Option<Role> {
        Role::ALL.into_iter().find(|r| r.name() == s)
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a request was refused. No variant carries the presented token, so neither the
/// status message nor a log line can leak it. Mapped to gRPC codes in `api::status`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AuthError {
    /// No `authorization` metadata (UNAUTHENTICATED).
    #[error("authorization: missing; send metadata `authorization: Bearer <token>`")]
    Missing,
    /// Present but not `Bearer <token>` in visible ASCII (UNAUTHENTICATED).
    #[error("authorization: malformed, {0}")]
    Malformed(&'static str),
    /// A well-formed token that is not in the table (UNAUTHENTICATED).
    #[error("authorization: unknown bearer token")]
    Unknown,
    /// A known token without the method's role (PERMISSION_DENIED).
    #[error("authorization: token `{token_name}` lacks role `{role}` needed by {method}")]
    MissingRole { token_name: String, role: Role, method: String },
}
