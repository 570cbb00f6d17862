//! A validated frame: what the planner receives after the API layer has checked a request.
//! Every value here is in domain units and already satisfies the documented limits.

use multigrasp_geometry::Point;
use multigrasp_geometry::depth::{Aabb, CropFrame};
use multigrasp_geometry::grasp::GripperKind;
use multigrasp_geometry::nalgebra::Isometry3;

/// One frame to plan, in the camera frame.
#[derive(Clone, Debug)]
pub struct Frame {
    pub frame_id: String,
    pub sequence: u64,
    /// Finite points only, camera frame, metres.
    pub points: Vec<Point>,
    /// Points (or valid depth pixels) received, before non-finite ones were dropped.
    pub input_points: usize,
    /// Points dropped because a coordinate was NaN or infinite.
    pub dropped_points: usize,
    pub camera_to_base: Option<Isometry3<f32>>,
    pub workspace: Option<Workspace>,
    pub options: PlanOptions,
}

/// The crop box and the frame it is axis-aligned in.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Workspace {
    pub bbox: Aabb,
    pub frame: CropFrame,
}

/// Which grippers to plan for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GripperSet {
    pub parallel: bool,
    pub vacuum: bool,
}

impl GripperSet {
    pub const BOTH: GripperSet = GripperSet { parallel: true, vacuum: true };

    pub fn contains(&self, g: GripperKind) -> bool {
        match g {
            GripperKind::Parallel => self.parallel,
            GripperKind::Vacuum => self.vacuum,
        }
    }

    pub fn insert(&mut self, g: GripperKind) {
        match g {
            GripperKind::Parallel => self.parallel = true,
            GripperKind::Vacuum => self.vacuum = true,
        }
    }

    pub fn iter(self) -> impl Iterator<Item = GripperKind> {
        GripperKind::ALL.into_iter().filter(move |g| self.contains(*g))
    }
}

/// How the gripper for each object is chosen (SPEC §3 switching strategy).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SwitchingPolicy {
    /// Majority vote of the model's gripper-selector head per object instance.
    Learned,
    /// Per object, the gripper whose best grasp has the larger per-frame z-score.
    ZScore,
    /// Both grippers stay candidates.
    None,
}

impl SwitchingPolicy {
    pub fn name(self) -> &'static str {
        match self {
            SwitchingPolicy::Learned => "learned",
            SwitchingPolicy::ZScore => "zscore",
            SwitchingPolicy::None => "none",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanOptions {
    pub grippers: GripperSet,
    pub max_grasps_per_gripper: usize,
    /// `None`: the planner's default policy.
    pub switching: Option<SwitchingPolicy>,
    pub min_score: f32,
    pub collision_check: bool,
    pub return_maps: bool,
}

impl PlanOptions {
    pub fn with_defaults(max_grasps_per_gripper: usize) -> Self {
        PlanOptions {
            grippers: GripperSet::BOTH,
            max_grasps_per_gripper,
            switching: None,
            min_score: 0.0,
            collision_check: true,
            return_maps: false,
        }
    }
}
