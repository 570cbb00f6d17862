//! The shared grasp types (`multigrasp_geometry::grasp`) on the wire and back: the server
//! writes its plans with [`parallel_to_wire`] / [`vacuum_to_wire`], and anything else that
//! answers in the planner's form (the cell's ground-truth planner) does the same; clients read
//! them back into the form the evaluator's export and the simulated arm take. Lossless: the
//! wire carries the same f32s.

use crate::v1 as pb;
use multigrasp_geometry::grasp::{PARALLEL_GRASP_HEIGHT, ParallelGrasp, VacuumGrasp};
use multigrasp_geometry::nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};

use crate::pose::{PoseError, vector};

fn object_id(id: i32) -> Option<u32> {
    u32::try_from(id).ok()
}

/// A parallel grasp from its wire form (camera frame).
pub fn parallel(g: &pb::Grasp) -> Result<ParallelGrasp, PoseError> {
    let Some(pb::grasp::Params::Parallel(p)) = &g.params else {
        return Err(PoseError::Missing { field: "grasp.parallel".into() });
    };
    Ok(ParallelGrasp {
        center: Point3::from(vector("grasp.position", g.position.as_ref())?),
        approach: vector("grasp.approach", g.approach.as_ref())?,
        angle: p.angle,
        width: p.width,
        depth: p.depth,
        score: g.score,
        object_id: object_id(g.object_id),
    })
}

/// A vacuum grasp from its wire form (camera frame).
pub fn vacuum(g: &pb::Grasp) -> Result<VacuumGrasp, PoseError> {
    let Some(pb::grasp::Params::Vacuum(v)) = &g.params else {
        return Err(PoseError::Missing { field: "grasp.vacuum".into() });
    };
    Ok(VacuumGrasp {
        contact: Point3::from(vector("grasp.position", g.position.as_ref())?),
        normal: vector("grasp.vacuum.normal", v.normal.as_ref())?,
        score: g.score,
        object_id: object_id(g.object_id),
    })
}

fn wire_vec3(v: &Vector3<f32>) -> pb::Vec3 {
    pb::Vec3 { x: v.x, y: v.y, z: v.z }
}

fn wire_quat(q: &UnitQuaternion<f32>) -> pb::Quaternion {
    pb::Quaternion { x: q.i, y: q.j, z: q.k, w: q.w }
}

fn wire_pose(iso: &Isometry3<f32>) -> pb::Pose {
    pb::Pose { translation: Some(wire_vec3(&iso.translation.vector)), rotation: Some(wire_quat(&iso.rotation)) }
}

/// An object id on the wire: −1 for none.
pub fn object_id_to_wire(id: Option<u32>) -> i32 {
    id.map_or(-1, |i| i as i32)
}

/// The wire form of a parallel grasp (camera frame), with its pose in the robot base frame
/// when the camera's extrinsics are known.
pub fn parallel_to_wire(g: &ParallelGrasp, camera_to_base: Option<&Isometry3<f32>>) -> pb::Grasp {
    let pose = g.pose();
    pb::Grasp {
        gripper: pb::GripperType::Parallel as i32,
        score: g.score,
        position: Some(wire_vec3(&g.center.coords)),
        rotation: Some(wire_quat(&pose.rotation)),
        approach: Some(wire_vec3(&g.approach)),
        object_id: object_id_to_wire(g.object_id),
        params: Some(pb::grasp::Params::Parallel(pb::ParallelGraspParams {
            width: g.width,
            depth: g.depth,
            angle: g.angle,
            height: PARALLEL_GRASP_HEIGHT,
        })),
        pose_in_base: camera_to_base.map(|t| wire_pose(&(t * pose))),
    }
}

/// The wire form of a vacuum grasp (camera frame), as [`parallel_to_wire`].
pub fn vacuum_to_wire(g: &VacuumGrasp, camera_to_base: Option<&Isometry3<f32>>) -> pb::Grasp {
    let pose = g.pose();
    pb::Grasp {
        gripper: pb::GripperType::Vacuum as i32,
        score: g.score,
        position: Some(wire_vec3(&g.contact.coords)),
        rotation: Some(wire_quat(&pose.rotation)),
        approach: Some(wire_vec3(&g.approach())),
        object_id: object_id_to_wire(g.object_id),
        params: Some(pb::grasp::Params::Vacuum(pb::VacuumGraspParams { normal: Some(wire_vec3(&g.normal)) })),
        pose_in_base: camera_to_base.map(|t| wire_pose(&(t * pose))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parallel_fields_map_one_to_one() {
        let g = pb::Grasp {
            gripper: pb::GripperType::Parallel as i32,
            score: 0.7,
            position: Some(pb::Vec3 { x: 0.1, y: 0.2, z: 0.3 }),
            approach: Some(pb::Vec3 { x: 0.0, y: 0.0, z: 1.0 }),
            object_id: -1,
            params: Some(pb::grasp::Params::Parallel(pb::ParallelGraspParams { width: 0.05, depth: 0.02, angle: 0.5, height: 0.02 })),
            ..Default::default()
        };
        let p = parallel(&g).unwrap();
        assert_eq!((p.center, p.width, p.depth, p.angle, p.score, p.object_id), (Point3::new(0.1, 0.2, 0.3), 0.05, 0.02, 0.5, 0.7, None));
        assert_eq!(vacuum(&g), Err(PoseError::Missing { field: "grasp.vacuum".into() }));
    }

    #[test]
    fn writers_and_readers_round_trip() {
        let p = ParallelGrasp {
            center: Point3::new(0.1, -0.2, 0.6),
            approach: Vector3::new(0.0, 0.6, 0.8),
            angle: 0.4,
            width: 0.05,
            depth: 0.02,
            score: 0.9,
            object_id: Some(3),
        };
        let w = parallel_to_wire(&p, None);
        assert_eq!((w.object_id, w.pose_in_base), (3, None));
        assert_eq!(parallel(&w), Ok(p));
        let v = VacuumGrasp { contact: Point3::new(0.0, 0.1, 0.5), normal: Vector3::new(0.0, 0.0, -1.0), score: 0.4, object_id: None };
        let t = Isometry3::translation(1.0, 2.0, 3.0);
        let w = vacuum_to_wire(&v, Some(&t));
        assert_eq!(w.object_id, -1);
        let base = w.pose_in_base.and_then(|p| p.translation).unwrap();
        assert_eq!((base.x, base.y, base.z), (1.0, 2.1, 3.5));
        assert_eq!(vacuum(&w), Ok(v));
    }

    #[test]
    fn grasps_in_base_frame_follow_the_transform() {
        let g = ParallelGrasp {
            center: multigrasp_geometry::nalgebra::Point3::new(0.0, 0.0, 0.5),
            approach: Vector3::z(),
            angle: 0.0,
            width: 0.05,
            depth: 0.02,
            score: 1.0,
            object_id: Some(2),
        };
        let t = Isometry3::translation(0.1, 0.2, 0.3);
        let pb = parallel_to_wire(&g, Some(&t));
        let base = pb.pose_in_base.unwrap().translation.unwrap();
        assert!((base.x - 0.1).abs() < 1e-6 && (base.z - 0.8).abs() < 1e-6);
        assert_eq!(pb.object_id, 2);
    }
}
