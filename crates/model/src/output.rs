//! What the model returns per frame: raw maps and decoded candidates, before any
//! post-processing (NMS, collision checks and switching live in the server).

use multigrasp_geometry::Point;
use multigrasp_geometry::grasp::{ParallelGrasp, VacuumGrasp};

/// One frame to plan on: camera-frame points, already cropped and sampled by the caller.
#[derive(Clone, Copy, Debug)]
pub struct ModelInput<'a> {
    pub points: &'a [Point],
}

/// Per-frame model output.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ModelOutput {
    /// Per input point, probability that it lies on an object.
    pub objectness: Vec<f32>,
    /// Per input point, predicted parallel graspness r̂_p ∈ [0, 1].
    pub parallel_graspness: Vec<f32>,
    /// Per input point, predicted vacuum graspness r̂_v ∈ [0, 1].
    pub vacuum_graspness: Vec<f32>,
    /// Per input point, softmax over (background, parallel, vacuum).
    pub selector: Vec<[f32; 3]>,
    /// Decoded parallel candidates, one per distinct seed, before NMS / collision checks.
    pub parallel: Vec<ParallelGrasp>,
    /// Input point index of each parallel candidate.
    pub parallel_seeds: Vec<u32>,
    /// Vacuum candidates, one per distinct seed with a trustworthy normal.
    pub vacuum: Vec<VacuumGrasp>,
    /// Input point index of each vacuum candidate.
    pub vacuum_seeds: Vec<u32>,
}
