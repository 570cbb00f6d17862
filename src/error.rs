//! Errors of planning a frame. The API layer maps each to one gRPC status code
//! (`api::status`), so every variant says which code it deserves by its meaning.

use std::time::Duration;

use multigrasp_api::RequestError;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// A request the API refuses: malformed (INVALID_ARGUMENT), not servable here
    /// (FAILED_PRECONDITION) or over a size limit (RESOURCE_EXHAUSTED); the field and why.
    /// Planners refuse frames the same way (e.g. too few points left after the crop).
    #[error(transparent)]
    Request(#[from] RequestError),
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

impl PlanError {
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        PlanError::Request(RequestError::invalid(field, reason))
    }

    pub fn precondition(field: impl Into<String>, reason: impl Into<String>) -> Self {
        PlanError::Request(RequestError::precondition(field, reason))
    }

    pub fn too_large(field: impl Into<String>, reason: impl Into<String>) -> Self {
        PlanError::Request(RequestError::too_large(field, reason))
    }

    pub fn deadline_in_queue(waited: Duration) -> Self {
        PlanError::DeadlineExceeded(format!(
            "frame could not be computed before its deadline (waited {:.1} ms in the queue)",
            waited.as_secs_f64() * 1e3
        ))
    }

    pub fn deadline_while_planning(elapsed: Duration) -> Self {
        PlanError::DeadlineExceeded(format!(
            "the deadline passed {:.1} ms into the call, while the frame was being planned",
            elapsed.as_secs_f64() * 1e3
        ))
    }

    /// The request field at fault, when there is one.
    pub fn field(&self) -> Option<&str> {
        match self {
            PlanError::Request(e) => Some(e.field()),
            _ => None,
        }
    }

    /// Label for metrics.
    pub fn kind(&self) -> &'static str {
        match self {
            PlanError::Request(RequestError::InvalidArgument { .. }) => "invalid_argument",
            PlanError::Request(RequestError::FailedPrecondition { .. }) => "failed_precondition",
            PlanError::Request(RequestError::TooLarge { .. }) | PlanError::QueueFull { .. } => "resource_exhausted",
            PlanError::DeadlineExceeded(_) => "deadline_exceeded",
            PlanError::ShuttingDown => "unavailable",
            PlanError::Internal(_) => "internal",
        }
    }
}
