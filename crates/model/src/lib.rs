//! MultiGraspNet (SPEC §3) on burn: a sparse-voxel U-Net backbone (MinkUNet14D), per-point
//! maps (objectness, parallel and vacuum graspness), a gripper selector, seed sampling, the
//! GSNet parallel refiner and a normal-based vacuum refiner; checkpoints in GSNet naming; and
//! a CPU inference engine with real batching.
//!
//! Two implementations of the learned stages share one pipeline ([`pipeline`]): the burn
//! module ([`model::MultiGraspNet`], trainable, any burn backend) and a fast CPU path
//! ([`fast::FastNet`], plain f32 buffers, fused gather–GEMM–scatter) with the same numerics.

pub mod backbone;
pub mod backend;
pub mod checkpoint;
pub mod config;
pub mod decode;
pub mod engine;
mod error;
pub mod fast;
pub mod fast_ops;
pub mod geometry;
pub mod heads;
pub mod mat;
pub mod model;
mod output;
pub mod parallel_refiner;
pub mod pipeline;
mod sampling;
pub mod scene;
pub mod sparse;
pub mod state;

pub use backend::BurnBackend;
pub use config::MultiGraspNetConfig;
pub use engine::{BatchSchedule, ComputePath, InferenceEngine, Provenance, WeightsOrigin};
pub use error::{ModelError, Result};
pub use model::MultiGraspNet;
pub use output::{ModelInput, ModelOutput};
pub use state::StateDict;
