//! Simulated dual-gripper world of multigrasp: a procedural object library with hidden
//! materials, physics-settled clutter (rapier3d), a RealSense-like depth camera, the grasp
//! physics shared by labels, evaluator and simulated arm, GSNet/SuctionNet-style labels, a
//! GraspNet-like dataset on disk and the AP evaluator.
pub mod camera;
pub mod cli;
pub mod dataset;
pub mod error;
pub mod eval;
pub mod grasp_physics;
pub mod io;
pub mod labels;
pub mod materials;
pub mod math;
pub mod mesh;
pub mod objects;
pub mod physics;
pub mod raycast;
pub mod scene;
pub mod spatial;

pub use error::{Result, SimError};
