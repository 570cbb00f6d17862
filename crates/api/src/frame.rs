//! A validated frame: what the planner receives after the API layer has checked a request.
//! Every value here is in domain units and already satisfies the documented limits.

use multigrasp_geometry::Point;
use multigrasp_geometry::camera::CameraIntrinsics;
use multigrasp_geometry::depth::{Aabb, CropFrame};
use multigrasp_geometry::grasp::{GripperKind, ParallelGrasp, VacuumGrasp};
use multigrasp_geometry::io::PointCloudData;
use multigrasp_geometry::nalgebra::{Isometry3, Vector3};
use multigrasp_geometry::plane::Plane;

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
    /// The pinhole camera the points came from, when known (always for a depth image): the
    /// free-space check then uses its pixel grid.
    pub camera: Option<CameraIntrinsics>,
    /// Known support surfaces from the request, camera frame, each facing the camera.
    pub known_supports: Vec<Plane>,
    pub workspace: Option<Workspace>,
    pub options: PlanOptions,
}

impl Frame {
    /// A cloud read from a file (camera frame, no pose, intrinsics or workspace), as `plan`
    /// and `model bench` plan it.
    pub fn from_file_cloud(frame_id: String, cloud: PointCloudData, options: PlanOptions) -> Frame {
        Frame {
            frame_id,
            sequence: 0,
            input_points: cloud.points.len() + cloud.dropped_non_finite,
            dropped_points: cloud.dropped_non_finite,
            points: cloud.points,
            camera_to_base: None,
            camera: None,
            known_supports: Vec::new(),
            workspace: None,
            options,
        }
    }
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
    /// Cap per object instance and gripper (`None`: none).
    pub max_grasps_per_object: Option<usize>,
    /// `None`: the planner's default policy.
    pub switching: Option<SwitchingPolicy>,
    pub min_score: f32,
    pub collision_check: bool,
    pub return_maps: bool,
    pub approach_limit: Option<ApproachLimit>,
}

/// Grasps must approach within a cone about `reference` (camera frame, unit length); per
/// gripper, `None` is no limit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ApproachLimit {
    pub reference: Vector3<f32>,
    pub parallel_max_rad: Option<f32>,
    pub vacuum_max_rad: Option<f32>,
}

impl ApproachLimit {
    pub fn allows_parallel(&self, g: &ParallelGrasp) -> bool {
        self.parallel_max_rad.is_none_or(|max| g.approach.angle(&self.reference) <= max)
    }
    /// The cup approaches against the surface normal.
    pub fn allows_vacuum(&self, g: &VacuumGrasp) -> bool {
        self.vacuum_max_rad.is_none_or(|max| (-g.normal).angle(&self.reference) <= max)
    }
}

impl PlanOptions {
    pub fn with_defaults(max_grasps_per_gripper: usize) -> Self {
        PlanOptions {
            grippers: GripperSet::BOTH,
            max_grasps_per_gripper,
            max_grasps_per_object: None,
            switching: None,
            min_score: 0.0,
            collision_check: true,
            return_maps: false,
            approach_limit: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use multigrasp_geometry::nalgebra::Point3;

    #[test]
    fn approach_limit_keeps_the_cone_about_the_reference() {
        let limit = ApproachLimit { reference: Vector3::z(), parallel_max_rad: Some(30f32.to_radians()), vacuum_max_rad: None };
        let parallel = |approach: Vector3<f32>| ParallelGrasp {
            center: Point3::origin(),
            approach: approach.normalize(),
            angle: 0.0,
            width: 0.05,
            depth: 0.02,
            score: 1.0,
            object_id: None,
        };
        assert!(limit.allows_parallel(&parallel(Vector3::new(0.0, 0.5, 1.0)))); // 26.6°
        assert!(!limit.allows_parallel(&parallel(Vector3::new(0.0, 0.7, 1.0)))); // 35°
        // The cup approaches against its normal; no vacuum limit here.
        let cup = |normal: Vector3<f32>| VacuumGrasp { contact: Point3::origin(), normal, score: 1.0, object_id: None };
        assert!(limit.allows_vacuum(&cup(Vector3::x())));
        let vac = ApproachLimit { vacuum_max_rad: Some(0.1), ..limit };
        assert!(vac.allows_vacuum(&cup(-Vector3::z())));
        assert!(!vac.allows_vacuum(&cup(Vector3::z())));
    }
}
