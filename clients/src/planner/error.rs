//! The client's errors, and the one place where tonic's local statuses are renamed to what
//! a user of gRPC expects.

use std::time::Duration;

use tonic::{Code, Status};

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("client config {field}: {reason}")]
    Config { field: &'static str, reason: String },
    #[error("invalid target {target:?}: {reason}")]
    Target { target: String, reason: String },
    #[error("invalid endpoint {endpoint}: {source}")]
    Endpoint { endpoint: String, source: tonic::transport::Error },
    #[error("cannot connect to {endpoint}: {source}")]
    Connect { endpoint: String, source: tonic::transport::Error },
    #[error("TLS {what}: {reason}")]
    Tls { what: &'static str, reason: String },
    #[error("cannot resolve {target}: {source}")]
    Dns { target: String, source: std::io::Error },
    #[error("{target} resolved to no address")]
    NoAddresses { target: String },
    #[error("planner answered {}: {}", .0.code(), .0.message())]
    Status(Status),
    #[error("frame {frame_id} failed: {message} (code {code}, field {field:?})")]
    Frame { frame_id: String, code: i32, message: String, field: String },
}

impl ClientError {
    /// The gRPC code of a call or frame failure; `None` for local configuration errors.
    pub fn code(&self) -> Option<Code> {
        match self {
            ClientError::Status(s) => Some(s.code()),
            ClientError::Frame { code, .. } => Some(Code::from(*code)),
            ClientError::Connect { .. } | ClientError::Dns { .. } | ClientError::NoAddresses { .. } => Some(Code::Unavailable),
            _ => None,
        }
    }

    pub(crate) fn deadline(what: &str, deadline: Duration) -> Self {
        ClientError::Status(Status::deadline_exceeded(format!("{what}: no answer within the {} ms deadline", deadline.as_millis())))
    }
}

impl From<Status> for ClientError {
    fn from(s: Status) -> Self {
        ClientError::Status(normalise(s))
    }
}

/// tonic reports its own `grpc-timeout` expiry as CANCELLED "Timeout expired"; gRPC users
/// (and the server, which rewrites it too) call that DEADLINE_EXCEEDED.
pub fn normalise(s: Status) -> Status {
    if s.code() == Code::Cancelled && s.message().contains("Timeout expired") {
        Status::deadline_exceeded(s.message().to_string())
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tonic_timeout_becomes_deadline_exceeded() {
        let e = ClientError::from(Status::cancelled("Timeout expired"));
        assert_eq!(e.code(), Some(Code::DeadlineExceeded));
        let e = ClientError::from(Status::cancelled("client went away"));
        assert_eq!(e.code(), Some(Code::Cancelled));
    }

    #[test]
    fn frame_errors_carry_their_code() {
        let e = ClientError::Frame { frame_id: "f".into(), code: 8, message: "queue full".into(), field: String::new() };
        assert_eq!(e.code(), Some(Code::ResourceExhausted));
    }
}
