//! The gRPC API: proto ↔ domain conversions, the service, and the error → status mapping.

pub mod convert;
pub mod service;
pub mod status;

pub use service::PlannerService;
