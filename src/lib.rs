//! multigrasp: a gRPC grasp-planning service for one robot arm carrying a parallel-jaw
//! gripper and a vacuum gripper on a tool changer.
//!
//! A frame's path: `multigrasp_api::request` validates a `PlanRequest` into a
//! [`frame::Frame`]; the
//! [`batcher`] queues it for the planner worker; a [`planner::Planner`] turns frames into
//! candidates; [`postprocess`] and `switching` make the [`plan::PlanOutcome`]; `api`
//! encodes it back into proto answers.

pub mod api;
mod auth;
pub mod batcher;
pub mod cli;
pub mod config;
pub mod error;
mod export;
#[doc(hidden)]
pub mod fuzz_targets;
mod metrics;
mod model_bench;
pub mod plan;
pub mod planner;
pub mod postprocess;
#[cfg(feature = "tools")]
pub mod predict;
mod probe;
#[cfg(feature = "tools")]
mod selector_eval;
pub mod server;
mod switching;
pub mod tls;

pub use config::Config;
pub use error::PlanError;
/// The validated frame and its options: the API crate's, which the planners take.
pub use multigrasp_api::frame;
