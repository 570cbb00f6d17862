//! Ground-truth grasp physics shared by labels, evaluator and the simulated arm.
pub mod parallel;
pub mod vacuum;

pub use parallel::{GripperModel, ParallelFailure, ParallelOutcome, execute_parallel};
pub use vacuum::{SuctionCupModel, VacuumOutcome, execute_vacuum};

use crate::scene::Scene;
use nalgebra::Point3;

/// Index into `Scene::objects` of the object whose surface sample is nearest to `p`, if any
/// lies within `max_distance` (graspnetAPI / suctionnetAPI assign each grasp to its nearest
/// object).
pub fn nearest_object(
    scene_points: &[Point3<f32>],
    owners: &[u32],
    p: &Point3<f32>,
    max_distance: f32,
) -> Option<usize> {
    let mut best = (max_distance * max_distance, None);
    for (q, &o) in scene_points.iter().zip(owners) {
        let d = (q - p).norm_squared();
        if d < best.0 {
            best = (d, Some(o as usize));
        }
    }
    best.1
}

/// The scene's collision points with their owners, computed once and reused by many grasps.
pub struct ScenePoints {
    pub points: Vec<Point3<f32>>,
    pub owners: Vec<u32>,
}

impl ScenePoints {
    pub fn new(scene: &Scene) -> Self {
        let (points, owners) = scene.surface_points();
        ScenePoints { points, owners }
    }
}
