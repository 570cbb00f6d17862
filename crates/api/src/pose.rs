//! Grasps as rigid poses in the robot base frame: what a motion planner takes. The wire's
//! grasp pose is in the camera frame (x axis = approach, graspnetAPI convention); the
//! camera-to-base extrinsic comes from the cell's hand-eye calibration.

use crate::v1 as pb;
use multigrasp_geometry::nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

/// Shortest quaternion accepted before normalisation (a zero quaternion is no rotation).
const MIN_QUATERNION_NORM: f32 = 1e-6;

/// A wire vector, quaternion or pose that cannot be used, with the field it came in.
#[derive(Debug, PartialEq)]
pub enum PoseError {
    Missing { field: String },
    NonFinite { field: String },
    ZeroQuaternion { field: String, norm: f32 },
}

impl PoseError {
    /// The wire field at fault.
    pub fn field(&self) -> &str {
        match self {
            PoseError::Missing { field } | PoseError::NonFinite { field } | PoseError::ZeroQuaternion { field, .. } => field,
        }
    }

    /// What is wrong with the field, without its name.
    pub fn reason(&self) -> String {
        match self {
            PoseError::Missing { .. } => "must be set".into(),
            PoseError::NonFinite { .. } => "components must be finite".into(),
            PoseError::ZeroQuaternion { norm, .. } => format!("quaternion of norm {norm} cannot be normalised"),
        }
    }
}

impl std::fmt::Display for PoseError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field(), self.reason())
    }
}

impl std::error::Error for PoseError {}

/// A wire vector, finite.
pub fn vector(field: &str, v: Option<&pb::Vec3>) -> Result<Vector3<f32>, PoseError> {
    let v = v.ok_or_else(|| PoseError::Missing { field: field.into() })?;
    let out = Vector3::new(v.x, v.y, v.z);
    if out.iter().all(|c| c.is_finite()) { Ok(out) } else { Err(PoseError::NonFinite { field: field.into() }) }
}

/// A wire quaternion, finite and long enough to normalise (it need not be unit).
pub fn rotation(field: &str, q: Option<&pb::Quaternion>) -> Result<UnitQuaternion<f32>, PoseError> {
    let q = q.ok_or_else(|| PoseError::Missing { field: field.into() })?;
    // In f64: the squares of finite f32 components near 1e20 and above overflow f32, and a
    // quaternion "normalised" by an infinite norm is all zeros (found by fuzzing).
    let raw = Quaternion::new(q.w as f64, q.x as f64, q.y as f64, q.z as f64);
    if !raw.coords.iter().all(|c| c.is_finite()) {
        return Err(PoseError::NonFinite { field: field.into() });
    }
    let norm = raw.norm();
    if norm < MIN_QUATERNION_NORM as f64 {
        return Err(PoseError::ZeroQuaternion { field: field.into(), norm: norm as f32 });
    }
    Ok(UnitQuaternion::from_quaternion(raw).cast::<f32>())
}

/// Wire pose `field` as an isometry (`p_target = R · p_source + t`); errors name
/// `field.translation` or `field.rotation`.
pub fn parse(field: &str, p: &pb::Pose) -> Result<Isometry3<f32>, PoseError> {
    let t = vector(&format!("{field}.translation"), p.translation.as_ref())?;
    let r = rotation(&format!("{field}.rotation"), p.rotation.as_ref())?;
    Ok(Isometry3::from_parts(Translation3::from(t), r))
}

/// A wire pose as an isometry (errors name `pose.translation` / `pose.rotation`).
pub fn from_pb(p: &pb::Pose) -> Result<Isometry3<f32>, PoseError> {
    parse("pose", p)
}

/// An isometry on the wire, e.g. for `PlanRequest.camera_to_base`.
pub fn to_pb(iso: &Isometry3<f32>) -> pb::Pose {
    let t = iso.translation.vector;
    let q = iso.rotation;
    pb::Pose { translation: Some(pb::Vec3 { x: t.x, y: t.y, z: t.z }), rotation: Some(pb::Quaternion { x: q.i, y: q.j, z: q.k, w: q.w }) }
}

/// The grasp's tool pose in the camera frame.
pub fn grasp_in_camera(g: &pb::Grasp) -> Result<Isometry3<f32>, PoseError> {
    let t = vector("grasp.position", g.position.as_ref())?;
    let r = rotation("grasp.rotation", g.rotation.as_ref())?;
    Ok(Isometry3::from_parts(Translation3::from(t), r))
}

/// The grasp's tool pose in the robot base frame: `camera_to_base · grasp_in_camera`. A finite
/// position that leaves the f32 range once moved into the base frame (e.g. 1.7e38 under a
/// rotated camera, found by fuzzing) is refused as non-finite, not passed on as inf/NaN.
pub fn grasp_in_base(g: &pb::Grasp, camera_to_base: &Isometry3<f32>) -> Result<Isometry3<f32>, PoseError> {
    let pose = camera_to_base * grasp_in_camera(g)?;
    if pose.translation.vector.iter().chain(pose.rotation.coords.iter()).all(|v| v.is_finite()) {
        Ok(pose)
    } else {
        Err(PoseError::NonFinite { field: "grasp.position".into() })
    }
}

/// A grasp ready for the arm: base-frame pose and what the gripper needs.
#[derive(Clone, Debug, PartialEq)]
pub struct BaseGrasp {
    pub gripper: pb::GripperType,
    pub score: f32,
    /// Tool pose in the base frame; x axis = approach.
    pub pose: Isometry3<f32>,
    /// Object instance in the frame; `None` when on no instance.
    pub object_id: Option<u32>,
    /// Parallel finger opening, m.
    pub width: Option<f32>,
}

impl BaseGrasp {
    pub fn from_grasp(g: &pb::Grasp, camera_to_base: &Isometry3<f32>) -> Result<Self, PoseError> {
        Ok(BaseGrasp {
            gripper: pb::GripperType::try_from(g.gripper).unwrap_or(pb::GripperType::Unspecified),
            score: g.score,
            pose: grasp_in_base(g, camera_to_base)?,
            object_id: u32::try_from(g.object_id).ok(),
            width: match &g.params {
                Some(pb::grasp::Params::Parallel(p)) if !p.width.is_finite() => {
                    return Err(PoseError::NonFinite { field: "grasp.parallel.width".into() });
                }
                Some(pb::grasp::Params::Parallel(p)) => Some(p.width),
                _ => None,
            },
        })
    }

    /// Unit approach direction in the base frame.
    pub fn approach(&self) -> Vector3<f32> {
        self.pose.rotation * Vector3::x()
    }
}

/// The frame's ranked picks (best first) in the base frame.
pub fn ranked_picks_in_base(plan: &pb::FramePlan, camera_to_base: &Isometry3<f32>) -> Result<Vec<BaseGrasp>, PoseError> {
    plan.switching.iter().flat_map(|s| s.ranked_picks.iter()).map(|g| BaseGrasp::from_grasp(g, camera_to_base)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::FRAC_PI_2;

    fn grasp(pos: [f32; 3], q: UnitQuaternion<f32>) -> pb::Grasp {
        pb::Grasp {
            gripper: pb::GripperType::Parallel as i32,
            score: 0.9,
            position: Some(pb::Vec3 { x: pos[0], y: pos[1], z: pos[2] }),
            rotation: Some(pb::Quaternion { x: q.i, y: q.j, z: q.k, w: q.w }),
            object_id: 3,
            params: Some(pb::grasp::Params::Parallel(pb::ParallelGraspParams { width: 0.04, ..Default::default() })),
            ..Default::default()
        }
    }

    /// Camera 0.6 m above the base origin looking straight down (optical z = −base z,
    /// x = base x, y = −base y): a rotation of π about x.
    fn overhead_camera() -> Isometry3<f32> {
        Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.6), UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI))
    }

    #[test]
    fn a_top_down_grasp_in_an_overhead_camera_points_down_in_base() {
        // Approach along the optical axis (camera +z): rotation taking x to z, i.e. −π/2 about y.
        let q = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -FRAC_PI_2);
        let g = grasp([0.1, 0.2, 0.55], q);
        let b = BaseGrasp::from_grasp(&g, &overhead_camera()).unwrap();
        // Hand-computed: (x, y, z) camera ↦ (x, −y, 0.6 − z) base.
        let t = b.pose.translation.vector;
        assert!((t - Vector3::new(0.1, -0.2, 0.05)).norm() < 1e-6, "{t}");
        assert!((b.approach() - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-6, "{}", b.approach());
        assert_eq!((b.object_id, b.width), (Some(3), Some(0.04)));
    }

    #[test]
    fn wire_round_trip_and_unnormalised_quaternions() {
        let iso = overhead_camera();
        assert!((from_pb(&to_pb(&iso)).unwrap().to_homogeneous() - iso.to_homogeneous()).norm() < 1e-6);
        let mut p = to_pb(&iso);
        p.rotation = Some(pb::Quaternion { x: 2.0, y: 0.0, z: 0.0, w: 0.0 });
        assert!((from_pb(&p).unwrap().rotation.angle() - std::f32::consts::PI).abs() < 1e-6);
        // Components whose squares overflow f32 still normalise (they made a zero rotation).
        p.rotation = Some(pb::Quaternion { x: 3e30, y: 0.0, z: 0.0, w: 3e30 });
        let q = from_pb(&p).unwrap().rotation;
        assert!((q.angle() - std::f32::consts::FRAC_PI_2).abs() < 1e-6, "{q:?}");
    }

    #[test]
    fn bad_poses_name_the_field() {
        let mut g = grasp([0.0; 3], UnitQuaternion::identity());
        g.rotation = Some(pb::Quaternion::default());
        assert_eq!(grasp_in_camera(&g), Err(PoseError::ZeroQuaternion { field: "grasp.rotation".into(), norm: 0.0 }));
        g.rotation = None;
        let missing = grasp_in_camera(&g).unwrap_err();
        assert_eq!(missing, PoseError::Missing { field: "grasp.rotation".into() });
        assert_eq!((missing.field(), missing.reason().as_str()), ("grasp.rotation", "must be set"));
        g.position = Some(pb::Vec3 { x: f32::NAN, y: 0.0, z: 0.0 });
        assert_eq!(grasp_in_camera(&g), Err(PoseError::NonFinite { field: "grasp.position".into() }));
    }
}
