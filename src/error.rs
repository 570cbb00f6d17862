//! Errors of planning a frame. The API layer maps each to one gRPC status code
//! (`api::status`), so every variant says which code it deserves by its meaning.

use std::time::Duration;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// Malformed input: the field and why (INVALID_ARGUMENT).
    #[error("{field}: {reason}")]
    InvalidArgument { field: String, reason: String },
    /// The request is well-formed but cannot be served in this state (FAILED_PRECONDITION).
    #[error("{field}: {reason}")]
    FailedPrecondition { field: String, reason: String },
    /// Input over a configured size limit (RESOURCE_EXHAUSTED).
    #[error("{field}: {reason}")]
    TooLarge { field: String, reason: String },
    /// Load shedding (RESOURCE_EXHAUSTED).
    #[error("planner queue is full ({capacity} frames waiting); retry with backoff")]
    QueueFull { capacity: usize },
    /// The deadline passed, or would pass before the frame could be computed.
    #[error("deadline exceeded: {0}")]
    DeadlineExceeded(String),
    /// Draining for shutdown (UNAVAILABLE: retry on another replica).
    #[error("server is shutting down; retry on another replica")]
    ShuttingDown,
    /// A bug or a failure inside the planner (INTERNAL).
    #[error("planner failed: {0}")]
    Internal(String),
}

impl From<multigrasp_api::RequestError> for PlanError {
    fn from(e: multigrasp_api::RequestError) -> Self {
        use multigrasp_api::RequestError as R;
        match e {
            R::InvalidArgument { field, reason } => PlanError::InvalidArgument { field, reason },
            R::FailedPrecondition { field, reason } => PlanError::FailedPrecondition { field, reason },
            R::TooLarge { field, reason } => PlanError::TooLarge { field, reason },
        }
    }
}

impl PlanError {
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        PlanError::InvalidArgument { field: field.into(), reason: reason.into() }
    }

    pub fn precondition(field: impl Into<String>, reason: impl Into<String>) -> Self {
        PlanError::FailedPrecondition { field: field.into(), reason: reason.into() }
    }

    pub fn too_large(field: impl Into<String>, reason: impl Into<String>) -> Self {
        PlanError::TooLarge { field: field.into(), reason: reason.into() }
    }

    pub fn deadline_in_queue(waited: Duration) -> Self {
        PlanError::DeadlineExceeded(format!(
            "frame could not be computed before its deadline (waited {:.1} ms in the queue)",
            waited.as_secs_f64() * 1e3
        ))
    }

    /// The request field at fault, when there is one.
    pub fn field(&self) -> Option<&str> {
        match self {
            PlanError::InvalidArgument { field, .. } | PlanError::FailedPrecondition { field, .. } | PlanError::TooLarge { field, .. } => {
                Some(field)
            }
            _ => None,
        }
    }

    /// Label for metrics.
    pub fn kind(&self) -> &'static str {
        match self {
            PlanError::InvalidArgument { .. } => "invalid_argument",
            PlanError::FailedPrecondition { .. } => "failed_precondition",
            PlanError::TooLarge { .. } | PlanError::QueueFull { .. } => "resource_exhausted",
            PlanError::DeadlineExceeded(_) => "deadline_exceeded",
            PlanError::ShuttingDown => "unavailable",
            PlanError::Internal(_) => "internal",
        }
    }
}
