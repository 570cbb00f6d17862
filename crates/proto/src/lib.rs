//! Generated code for the `multigrasp.v1` protobuf package. The only hand-written item is
//! [`code_name`], the wire name of a gRPC status code, shared by the server's metrics and
//! the clients' reports; the conversions that validate messages live with their users (the
//! server's `api` module, the client crate).

pub mod v1 {
    #![allow(clippy::all, missing_docs)]
    tonic::include_proto!("multigrasp.v1");
}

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
