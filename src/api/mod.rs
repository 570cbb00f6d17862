//! The gRPC API: proto ↔ domain conversions, the service, and the error → status mapping.

mod convert;
mod deadline;
mod service;
mod status;

pub use deadline::{DEADLINE_LEAD, DeadlineLayer};
pub use service::{PlannerService, STREAM_PIPELINE_DEPTH, parse_grpc_timeout};
pub(crate) use status::{auth_status, code_name};
