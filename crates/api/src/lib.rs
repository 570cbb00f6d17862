//! The `multigrasp.v1` API that the server and its clients share: the generated code
//! ([`v1`]), requests validated into domain [`frame`]s under the [`limits`] ([`request`],
//! refusals as [`RequestError`] with their status codes), packed clouds ([`cloud`]), grasps
//! and poses between the wire and the geometry types ([`grasps`], [`pose`]), and
//! [`code_name`], the wire name of a status code for metrics and reports. The server encodes
//! its own plan outcomes (its `api` module).

pub mod v1 {
    #![allow(clippy::all, missing_docs)]
    tonic::include_proto!("multigrasp.v1");
}

pub mod cloud;
mod error;
pub mod frame;
#[doc(hidden)]
pub mod fuzz_targets;
pub mod grasps;
pub mod limits;
pub mod pose;
pub mod request;

pub use error::RequestError;
pub use frame::Frame;
pub use limits::Limits;
pub use request::{Served, frame_from_request};

/// Encoded `FileDescriptorSet` of every multigrasp proto, for gRPC server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("multigrasp_descriptor");

/// The wire name of a status code (`INVALID_ARGUMENT`, …): the label of metrics and reports.
pub fn code_name(c: tonic::Code) -> &'static str {
    use tonic::Code;
    match c {
        Code::Ok => "OK",
        Code::Cancelled => "CANCELLED",
        Code::Unknown => "UNKNOWN",
        Code::InvalidArgument => "INVALID_ARGUMENT",
        Code::DeadlineExceeded => "DEADLINE_EXCEEDED",
        Code::NotFound => "NOT_FOUND",
        Code::AlreadyExists => "ALREADY_EXISTS",
        Code::PermissionDenied => "PERMISSION_DENIED",
        Code::ResourceExhausted => "RESOURCE_EXHAUSTED",
        Code::FailedPrecondition => "FAILED_PRECONDITION",
        Code::Aborted => "ABORTED",
        Code::OutOfRange => "OUT_OF_RANGE",
        Code::Unimplemented => "UNIMPLEMENTED",
        Code::Internal => "INTERNAL",
        Code::Unavailable => "UNAVAILABLE",
        Code::DataLoss => "DATA_LOSS",
        Code::Unauthenticated => "UNAUTHENTICATED",
    }
}
