//! The one mapping from domain errors to gRPC status codes (SPEC §6).

use tonic::{Code, Status};

use crate::auth::AuthError;
use crate::error::PlanError;
use multigrasp_api::v1 as pb;

pub fn code(e: &PlanError) -> Code {
    match e {
        PlanError::Request(r) => r.code(),
        PlanError::QueueFull { .. } => Code::ResourceExhausted,
        PlanError::DeadlineExceeded(_) => Code::DeadlineExceeded,
        PlanError::ShuttingDown => Code::Unavailable,
        PlanError::Internal(_) => Code::Internal,
    }
}

pub fn to_status(e: &PlanError) -> Status {
    Status::new(code(e), e.to_string())
}

/// Refusals of the authentication layer: who are you (UNAUTHENTICATED) against you may
/// not (PERMISSION_DENIED).
pub fn auth_code(e: &AuthError) -> Code {
    match e {
        AuthError::Missing | AuthError::Malformed(_) | AuthError::Unknown => Code::Unauthenticated,
        AuthError::MissingRole { .. } => Code::PermissionDenied,
    }
}

pub fn auth_status(e: &AuthError) -> Status {
    Status::new(auth_code(e), e.to_string())
}

/// A per-frame error inside a `FramePlan`.
pub fn frame_error(e: &PlanError) -> pb::FrameError {
    pb::FrameError { code: code(e) as i32, message: e.to_string(), field: e.field().unwrap_or_default().to_string() }
}

pub use multigrasp_api::code_name;
