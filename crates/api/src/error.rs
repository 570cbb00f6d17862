//! Why a request was refused, with the gRPC status code each reason deserves.

use tonic::{Code, Status};

/// A refused request: the field at fault and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RequestError {
    /// Malformed input (INVALID_ARGUMENT).
    #[error("{field}: {reason}")]
    InvalidArgument { field: String, reason: String },
    /// Well-formed but not servable by this planner (FAILED_PRECONDITION).
    #[error("{field}: {reason}")]
    FailedPrecondition { field: String, reason: String },
    /// Over a configured size limit (RESOURCE_EXHAUSTED).
    #[error("{field}: {reason}")]
    TooLarge { field: String, reason: String },
}

impl RequestError {
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        RequestError::InvalidArgument { field: field.into(), reason: reason.into() }
    }

    pub fn precondition(field: impl Into<String>, reason: impl Into<String>) -> Self {
        RequestError::FailedPrecondition { field: field.into(), reason: reason.into() }
    }

    pub fn too_large(field: impl Into<String>, reason: impl Into<String>) -> Self {
        RequestError::TooLarge { field: field.into(), reason: reason.into() }
    }

    /// The request field at fault.
    pub fn field(&self) -> &str {
        match self {
            RequestError::InvalidArgument { field, .. }
            | RequestError::FailedPrecondition { field, .. }
            | RequestError::TooLarge { field, .. } => field,
        }
    }

    pub fn code(&self) -> Code {
        match self {
            RequestError::InvalidArgument { .. } => Code::InvalidArgument,
            RequestError::FailedPrecondition { .. } => Code::FailedPrecondition,
            RequestError::TooLarge { .. } => Code::ResourceExhausted,
        }
    }
}

/// A bad pose, vector or quaternion in a request is an invalid argument naming its field.
impl From<crate::pose::PoseError> for RequestError {
    fn from(e: crate::pose::PoseError) -> Self {
        RequestError::invalid(e.field(), e.reason())
    }
}

impl From<RequestError> for Status {
    fn from(e: RequestError) -> Status {
        Status::new(e.code(), e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_reason_has_its_code_and_names_the_field() {
        for (e, code) in [
            (RequestError::invalid("cloud.xyz_le_f32", "empty"), Code::InvalidArgument),
            (RequestError::precondition("options.switching", "no selector"), Code::FailedPrecondition),
            (RequestError::too_large("depth", "too many pixels"), Code::ResourceExhausted),
        ] {
            let status = Status::from(e.clone());
            assert_eq!(status.code(), code);
            assert!(status.message().starts_with(&format!("{}: ", e.field())), "{}", status.message());
        }
    }
}
