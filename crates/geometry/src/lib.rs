//! Point-cloud geometry core of multigrasp: the kernels every planner stage rests on.
//!
//! Points are `[f32; 3]` in metres; every fallible function returns [`GeometryError`].
pub use nalgebra;

pub mod camera;
mod coords;
pub mod cylinder;
pub mod depth;
mod error;
pub mod fps;
#[doc(hidden)]
pub mod fuzz_targets;
pub mod grasp;
mod grid;
pub mod gripper;
pub mod instances;
pub mod io;
pub mod kernel_map;
pub mod neighbors;
pub mod nms;
pub mod normals;
pub mod plane;
pub mod range_image;
pub mod render;
pub mod synthetic;
pub mod voxel;

pub use error::{GeometryError, Result};

/// A 3D point of a cloud, metres: the type every cloud has where it crosses a crate boundary
/// (planner input, model input, training frames, file readers). A single location that
/// geometry is done on (a grasp centre, a contact) is a `nalgebra::Point3<f32>`.
pub type Point = [f32; 3];
