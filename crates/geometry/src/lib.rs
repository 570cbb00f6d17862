//! Point-cloud geometry core of multigrasp: the kernels every planner stage rests on.
pub use nalgebra;

pub mod grasp;
