//! The ground truth's own best grasps, scored as a planner's to show the metric's ceiling.

use super::{FramePredictions, camera_pose};
use crate::dataset::{Dataset, FrameMeta};
use crate::error::Result;
use crate::labels::{LabelConfig, ObjectLabels};
use crate::scene::SceneObject;
use multigrasp_geometry::grasp::{ParallelGrasp, VacuumGrasp, fibonacci_views};
use nalgebra::Point3;

/// Ground-truth candidates per object and gripper handed to the evaluator's NMS.
const GT_CANDIDATES_PER_OBJECT: usize = 200;
/// Highest μ level (1-based, μ ≤ 0.4) of the ground-truth parallel grasps.
const GT_MAX_LEVEL: u8 = 2;

/// One object's best ground-truth grasps (world frame).
#[derive(Clone, Debug, Default)]
pub struct ObjectGroundTruth {
    /// Label grasps that are collision-free in the scene and force-closed up to the asked μ
    /// level, spread over the object (at most `GT_CANDIDATES_PER_OBJECT`), score 1 − 0.1 · level.
    pub parallel: Vec<ParallelGrasp>,
    /// Vacuum points of positive scene quality (seal × wrench, 0 in collision), best first.
    pub vacuum: Vec<VacuumGrasp>,
}

/// The ground truth's best grasps of one scene object from its object-level labels, its
/// scene collision mask (per label grasp) and its scene vacuum quality (per vacuum point);
/// parallel grasps force-closed at μ levels 1 ..= `max_level` (1-based, `MU_LEVELS`).
pub fn object_ground_truth(
    obj: &SceneObject,
    labels: &ObjectLabels,
    collision_free: &[bool],
    vacuum_quality: &[f32],
    lc: &LabelConfig,
    max_level: u8,
) -> ObjectGroundTruth {
    let (na, nd) = (lc.num_angles, lc.depths.len());
    let views = fibonacci_views(lc.num_views);
    let mut best: Vec<ParallelGrasp> = Vec::new();
    for (i, (&s, &f)) in labels.scores.iter().zip(collision_free).enumerate() {
        if s == 0 || s > max_level || !f {
            continue;
        }
        let d = i % nd;
        let a = (i / nd) % na;
        let v = (i / (nd * na)) % lc.num_views;
        let p = i / (nd * na * lc.num_views);
        let g = ParallelGrasp {
            center: Point3::from(labels.points[p]),
            approach: -views[v],
            angle: lc.angle(a),
            width: labels.widths[i],
            depth: lc.depths[d],
            score: 1.0 - 0.1 * f32::from(s),
            object_id: None,
        };
        best.push(g.transformed(&obj.pose));
    }
    // Spread the candidates over the object (NMS and top-k pick among them).
    let step = (best.len() / GT_CANDIDATES_PER_OBJECT).max(1);
    let parallel = best.into_iter().step_by(step).take(GT_CANDIDATES_PER_OBJECT).collect();
    let mut vacuum: Vec<VacuumGrasp> = labels
        .vacuum_points
        .iter()
        .zip(&labels.vacuum_normals)
        .zip(vacuum_quality)
        .filter(|(_, q)| **q > 0.0)
        .map(|((&p, n), &q)| VacuumGrasp { contact: obj.pose * Point3::from(p), normal: obj.pose.rotation * n, score: q, object_id: None })
        .collect();
    vacuum.sort_by(|a, b| b.score.total_cmp(&a.score));
    vacuum.truncate(GT_CANDIDATES_PER_OBJECT);
    ObjectGroundTruth { parallel, vacuum }
}

/// The ground truth's best grasps of a frame (camera frame): for each object, its label grasps
/// that are collision-free and force-closed at the lowest friction level, and its best vacuum
/// points. Scoring these should approach the metric's ceiling (a sanity check of the metric).
pub fn ground_truth_predictions(ds: &Dataset, scene_id: u32, meta: &FrameMeta) -> Result<FramePredictions> {
    let scene = ds.scene(scene_id)?;
    let cam_inv = camera_pose(meta).inverse();
    let mut parallel = Vec::new();
    let mut vacuum = Vec::new();
    for obj in &scene.objects {
        let labels = ds.object_labels(obj.model.id)?;
        let free = ds.collision_free(scene_id, obj.model.id)?;
        let quality = ds.vacuum_quality(scene_id, obj.model.id)?;
        let gt = object_ground_truth(obj, &labels, &free, &quality, &ds.config.labels, GT_MAX_LEVEL);
        parallel.extend(gt.parallel.iter().map(|g| g.transformed(&cam_inv)));
        vacuum.extend(gt.vacuum.iter().map(|g| g.transformed(&cam_inv)));
    }
    Ok(FramePredictions { parallel: Some(parallel), vacuum: Some(vacuum) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use multigrasp_geometry::grasp::viewpoint_to_matrix;
    use nalgebra::{Isometry3, Point3, Vector3};

    #[test]
    fn object_ground_truth_keeps_free_grasps_up_to_the_level_and_cup_points_by_quality() {
        use crate::objects::{ObjectLibrary, ObjectSplit};
        let lc = LabelConfig::coarse();
        let lib = ObjectLibrary::standard().unwrap();
        let model = lib.get(lib.ids_in(ObjectSplit::Seen)[0]).unwrap().clone();
        let (nv, na, nd) = (lc.num_views, lc.num_angles, lc.depths.len());
        let per_point = nv * na * nd;
        let index = |p: usize, v: usize, a: usize, d: usize| ((p * nv + v) * na + a) * nd + d;
        let mut scores = vec![0u8; 2 * per_point];
        let mut widths = vec![0.0f32; 2 * per_point];
        let mut free = vec![true; 2 * per_point];
        let kept_a = index(0, 3, 1, 1);
        let kept_b = index(1, 0, 2, 0);
        let too_slippery = index(0, 4, 0, 0);
        let in_collision = index(1, 5, 0, 1);
        for (i, level, w) in [(kept_a, 1, 0.04), (kept_b, 2, 0.05), (too_slippery, 3, 0.03), (in_collision, 1, 0.02)] {
            scores[i] = level;
            widths[i] = w;
        }
        free[in_collision] = false;
        let labels = ObjectLabels {
            object_id: model.id,
            num_views: nv,
            num_angles: na,
            num_depths: nd,
            points: vec![[0.0, 0.0, 0.01], [0.02, 0.0, 0.01]],
            scores,
            widths,
            vacuum_points: vec![[0.0, 0.0, 0.02], [0.01, 0.0, 0.02], [0.02, 0.0, 0.02]],
            vacuum_normals: vec![Vector3::z(); 3],
            seal: vec![1.0; 3],
        };
        let pose = Isometry3::translation(0.1, -0.2, 0.0);
        let obj = SceneObject { instance: 4, model, pose };
        let gt = object_ground_truth(&obj, &labels, &free, &[0.5, 0.0, 0.9], &lc, 2);

        // Level 1 and 2, collision-free; in the world frame; score 1 − 0.1 · level.
        assert_eq!(gt.parallel.len(), 2);
        let (a, b) = (&gt.parallel[0], &gt.parallel[1]);
        assert!((a.center - Point3::new(0.1, -0.2, 0.01)).norm() < 1e-6);
        assert!((b.center - Point3::new(0.12, -0.2, 0.01)).norm() < 1e-6);
        assert!((a.score - 0.9).abs() < 1e-6 && (b.score - 0.8).abs() < 1e-6);
        assert_eq!((a.width, a.depth), (0.04, lc.depths[1]));
        assert_eq!((b.width, b.depth), (0.05, lc.depths[0]));
        let views = fibonacci_views(nv);
        let expected = viewpoint_to_matrix(&-views[3], lc.angle(1)).into_inner();
        assert!((a.rotation().matrix() - expected).norm() < 1e-6);
        // Cup points of positive quality, best first, in the world frame.
        let v: Vec<(f32, f32)> = gt.vacuum.iter().map(|g| (g.score, g.contact.x)).collect();
        assert_eq!(v.len(), 2);
        assert_eq!(v[0].0, 0.9);
        assert!((v[0].1 - 0.12).abs() < 1e-6 && (v[1].1 - 0.1).abs() < 1e-6);
    }
}
