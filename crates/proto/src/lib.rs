//! Generated code for the `multigrasp.v1` protobuf package, nothing hand-written: the
//! conversions that validate these messages live with their users (the server's `api`
//! module, the client crate).

pub mod v1 {
    #![allow(clippy::all, missing_docs)]
    tonic::include_proto!("multigrasp.v1");
}

/// Encoded `FileDescriptorSet` of every multigrasp proto, for gRPC server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("multigrasp_descriptor");
