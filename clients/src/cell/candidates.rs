//! Planner answers turned into robot targets: each grasp becomes the TCP pose of its tool in
//! the robot base frame.
use multigrasp_api::v1 as pb;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use super::CellError;
use crate::planner::pose::grasp_in_camera;
use crate::robot::ToolId;

/// One pick the cell can execute.
#[derive(Clone, Debug, PartialEq)]
pub struct PickCandidate {
    pub tool: ToolId,
    pub score: f32,
    /// TCP target, base frame: fingertip midpoint (parallel) or cup lip centre (vacuum),
    /// x axis along the approach.
    pub tcp: Isometry3<f64>,
    /// Finger opening the planner asks for, m (0 for vacuum).
    pub width: f64,
    /// The planner's instance id in this frame (-1 when none).
    pub object_id: i32,
    /// Grasp point (parallel centre, vacuum contact), base frame.
    pub point: Point3<f64>,
}

impl PickCandidate {
    pub fn approach(&self) -> Vector3<f64> {
        self.tcp.rotation * Vector3::x()
    }
}

/// Converts a camera-frame grasp of the planner into a base-frame pick.
pub fn from_grasp(g: &pb::Grasp, camera_to_base: &Isometry3<f64>) -> Result<PickCandidate, CellError> {
    let pose = grasp_in_camera(g)?.cast::<f64>();
    let (position, rot) = (pose.translation.vector, pose.rotation);
    let approach = rot * Vector3::x();
    let (tool, tip, width) = match &g.params {
        Some(pb::grasp::Params::Parallel(p)) => {
            // The TCP is the fingertip midpoint: `depth` past the grasp point along the approach.
            let depth = p.depth as f64;
            let width = p.width as f64;
            if !(depth.is_finite() && width.is_finite() && width >= 0.0) {
                return Err(CellError::BadGrasp { field: "parallel", reason: format!("width {width}, depth {depth}") });
            }
            (ToolId::Parallel, position + approach * depth, width)
        }
        Some(pb::grasp::Params::Vacuum(_)) => (ToolId::Vacuum, position, 0.0),
        None => return Err(CellError::BadGrasp { field: "params", reason: "neither parallel nor vacuum".into() }),
    };
    let tcp_camera = Isometry3::from_parts(Translation3::from(tip), rot);
    Ok(PickCandidate {
        tool,
        score: g.score,
        tcp: camera_to_base * tcp_camera,
        width,
        object_id: g.object_id,
        point: camera_to_base * Point3::from(position),
    })
}

/// The equivalent TCP orientation nearest to `current`: a parallel gripper is symmetric
/// under a half turn about the approach, a suction cup under any turn. Saves wrist travel.
pub fn nearest_equivalent(c: &PickCandidate, current: &UnitQuaternion<f64>) -> Isometry3<f64> {
    /// Turns about the approach tried for the cup (15° apart).
    const CUP_STEPS: usize = 24;
    let steps: Vec<f64> = match c.tool {
        ToolId::Parallel => vec![0.0, std::f64::consts::PI],
        ToolId::Vacuum => (0..CUP_STEPS).map(|i| i as f64 * std::f64::consts::TAU / CUP_STEPS as f64).collect(),
    };
    let best = steps
        .into_iter()
        .map(|a| c.tcp.rotation * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), a))
        .min_by(|a, b| a.angle_to(current).total_cmp(&b.angle_to(current)))
        .unwrap_or(c.tcp.rotation);
    Isometry3::from_parts(c.tcp.translation, best)
}

/// Keeps the points (camera frame) that lie in the base-frame workspace box.
pub fn crop_to_workspace(points: &[[f32; 3]], camera_to_base: &Isometry3<f64>, ws: &super::layout::BaseBox) -> Vec<[f32; 3]> {
    points.iter().filter(|p| ws.contains(&(camera_to_base * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)))).copied().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parallel_tcp_is_depth_past_the_grasp_point_in_base() {
        // Camera 0.6 m above the base origin looking down (camera z = base −z).
        let cam = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.6),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        // Approach along camera +z (into the scene): rotation taking x to z.
        let r = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -std::f64::consts::FRAC_PI_2);
        let g = pb::Grasp {
            gripper: pb::GripperType::Parallel as i32,
            score: 0.9,
            position: Some(pb::Vec3 { x: 0.1, y: 0.0, z: 0.5 }),
            rotation: Some(pb::Quaternion { x: r.i as f32, y: r.j as f32, z: r.k as f32, w: r.w as f32 }),
            params: Some(pb::grasp::Params::Parallel(pb::ParallelGraspParams { width: 0.04, depth: 0.02, angle: 0.0, height: 0.02 })),
            ..Default::default()
        };
        let c = from_grasp(&g, &cam).unwrap();
        // Grasp point: camera (0.1, 0, 0.5) → base (0.1, 0, 0.1); the TCP 2 cm further down.
        assert!((c.point - Point3::new(0.1, 0.0, 0.1)).norm() < 1e-6, "{}", c.point);
        assert!((c.tcp.translation.vector - Vector3::new(0.1, 0.0, 0.08)).norm() < 1e-6);
        assert!((c.approach() - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-6);
        // The half-turned grasp is the one nearest to a wrist already half-turned.
        let flipped = c.tcp.rotation * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let near = nearest_equivalent(&c, &flipped);
        assert!(near.rotation.angle_to(&flipped) < 1e-6);
        let bad = pb::Grasp { rotation: Some(pb::Quaternion::default()), ..g };
        assert!(matches!(from_grasp(&bad, &cam), Err(CellError::BadPose(e)) if e.field() == "grasp.rotation"));
    }
}
