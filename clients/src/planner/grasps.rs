//! Wire grasps back into the shared grasp types (`multigrasp_geometry::grasp`), the form the
//! evaluator's export and the simulated arm take. Lossless: the wire carries the same f32s.

use multigrasp_geometry::grasp::{ParallelGrasp, VacuumGrasp};
use multigrasp_geometry::nalgebra::{Point3, Vector3};
use multigrasp_proto::v1 as pb;

use super::pose::PoseError;

fn vector(field: &'static str, v: Option<&pb::Vec3>) -> Result<Vector3<f32>, PoseError> {
    let v = v.ok_or(PoseError::Missing { field })?;
    let out = Vector3::new(v.x, v.y, v.z);
    if out.iter().all(|c| c.is_finite()) { Ok(out) } else { Err(PoseError::NonFinite { field }) }
}

fn object_id(id: i32) -> Option<u32> {
    u32::try_from(id).ok()
}

/// A parallel grasp from its wire form (camera frame).
pub fn parallel(g: &pb::Grasp) -> Result<ParallelGrasp, PoseError> {
    let Some(pb::grasp::Params::Parallel(p)) = &g.params else {
        return Err(PoseError::Missing { field: "grasp.parallel" });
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
        return Err(PoseError::Missing { field: "grasp.vacuum" });
    };
    Ok(VacuumGrasp {
        contact: Point3::from(vector("grasp.position", g.position.as_ref())?),
        normal: vector("grasp.vacuum.normal", v.normal.as_ref())?,
        score: g.score,
        object_id: object_id(g.object_id),
    })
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
        assert_eq!(vacuum(&g), Err(PoseError::Missing { field: "grasp.vacuum" }));
    }
}
