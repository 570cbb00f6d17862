//! AP evaluator after graspnetAPI (parallel) and suctionnetAPI (vacuum), SPEC §5, on the
//! simulated benchmark; prints the paper's Table I layout and writes JSON.
mod ground_truth;
mod metric;
mod predictions;
mod report;

pub use ground_truth::{ObjectGroundTruth, ground_truth_predictions, object_ground_truth};
pub use metric::{PrecisionTable, VACUUM_THRESHOLDS, evaluate_parallel, evaluate_vacuum, select_parallel, select_vacuum};
pub use predictions::{read_predictions, write_predictions};
pub use report::{ApSummary, EvaluationReport, SplitReport};

use crate::camera::CameraKind;
use crate::dataset::{Dataset, FrameMeta};
use crate::error::Result;
use crate::grasp_physics::{GripperModel, ScenePoints, SuctionCupModel};
use crate::labels::MU_LEVELS;
use crate::scene::{Scene, SceneSplit};
use multigrasp_geometry::grasp::{ParallelGrasp, VacuumGrasp};
use multigrasp_geometry::gripper::JawGeometry;
use nalgebra::{Isometry3, Matrix4};
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvalConfig {
    /// Precision@k for k = 1..=top_k (50).
    pub top_k: usize,
    /// Grasps kept per object after NMS (10).
    pub per_object: usize,
    /// Parallel NMS: translation (m) and rotation (degrees) thresholds.
    pub nms_translation: f32,
    pub nms_rotation_deg: f32,
    /// Vacuum NMS translation threshold, m.
    pub vacuum_nms_translation: f32,
    /// Grasps farther than this from every object are assigned to none (and fail), m.
    pub assign_distance: f32,
    pub gripper: GripperModel,
    pub cup: SuctionCupModel,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            top_k: 50,
            per_object: 10,
            nms_translation: 0.03,
            nms_rotation_deg: 30.0,
            vacuum_nms_translation: 0.02,
            assign_distance: 0.05,
            gripper: GripperModel::default(),
            cup: SuctionCupModel::default(),
        }
    }
}

/// Predictions of one frame, camera frame (as a planner sees the depth image).
#[derive(Clone, Debug, Default)]
pub struct FramePredictions {
    pub parallel: Option<Vec<ParallelGrasp>>,
    pub vacuum: Option<Vec<VacuumGrasp>>,
}

/// Per-scene result: precision tables averaged over the scene's evaluated frames.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SceneResult {
    pub scene_id: u32,
    pub frames: usize,
    pub parallel: Option<PrecisionTable>,
    pub vacuum: Option<PrecisionTable>,
    /// Every predicted grasp (not only the scored top k) against the true table top.
    #[serde(default)]
    pub support_contacts: SupportContacts,
}

/// How many predicted grasps touch or cross the table: a jaw part (the cell's
/// `JawGeometry`: fingers and palm) more than `SUPPORT_CONTACT_M` below the table top, or a
/// cup contact less than that above it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SupportContacts {
    pub parallel_touching: usize,
    pub parallel_total: usize,
    pub vacuum_touching: usize,
    pub vacuum_total: usize,
}

impl std::ops::AddAssign for SupportContacts {
    fn add_assign(&mut self, o: Self) {
        self.parallel_touching += o.parallel_touching;
        self.parallel_total += o.parallel_total;
        self.vacuum_touching += o.vacuum_touching;
        self.vacuum_total += o.vacuum_total;
    }
}

/// The margin of `SupportContacts`, m: the server's gripper tolerance (2 mm) and 1 mm more.
pub const SUPPORT_CONTACT_M: f32 = 0.003;

/// Whether a world-frame jaw grasp reaches below the table top (z = 0).
fn jaw_touches_table(g: &ParallelGrasp, jaw: &JawGeometry) -> bool {
    let mut local = Vec::new();
    for f in jaw.fingers(g.width, g.depth) {
        f.sample(0.003, &mut local);
    }
    jaw.palm(g.width, g.depth).sample(0.003, &mut local);
    let rotation = g.rotation();
    local.iter().any(|l| (g.center + rotation * l).z < -SUPPORT_CONTACT_M)
}

/// Camera → world pose of a frame.
pub fn camera_pose(meta: &FrameMeta) -> Isometry3<f32> {
    let m = Matrix4::from_fn(|i, j| meta.camera_pose[i][j]);
    let r = nalgebra::Rotation3::from_matrix(&m.fixed_view::<3, 3>(0, 0).into_owned());
    Isometry3::from_parts(nalgebra::Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]), nalgebra::UnitQuaternion::from_rotation_matrix(&r))
}

/// Evaluates the frames of one scene; `frames[i]` are the predictions of view i (camera frame).
pub fn evaluate_scene(scene: &Scene, scene_id: u32, frames: &[(FrameMeta, FramePredictions)], cfg: &EvalConfig) -> SceneResult {
    let points = ScenePoints::new(scene);
    let mut par = Vec::new();
    let mut vac = Vec::new();
    let mut contacts = SupportContacts::default();
    let jaw = JawGeometry::default();
    for (meta, pred) in frames {
        let pose = camera_pose(meta);
        if let Some(p) = &pred.parallel {
            let world: Vec<ParallelGrasp> = p.iter().map(|g| g.transformed(&pose)).collect();
            contacts.parallel_total += world.len();
            contacts.parallel_touching += world.iter().filter(|g| jaw_touches_table(g, &jaw)).count();
            par.push(evaluate_parallel(scene, &points, &world, cfg));
        }
        if let Some(v) = &pred.vacuum {
            let world: Vec<VacuumGrasp> = v.iter().map(|g| g.transformed(&pose)).collect();
            contacts.vacuum_total += world.len();
            contacts.vacuum_touching += world.iter().filter(|g| g.contact.z < SUPPORT_CONTACT_M).count();
            vac.push(evaluate_vacuum(scene, &points, &world, cfg));
        }
    }
    let mean = |t: &Vec<PrecisionTable>, levels| {
        (!t.is_empty()).then(|| PrecisionTable::mean_with(&t.iter().collect::<Vec<_>>(), cfg.top_k, levels))
    };
    SceneResult {
        scene_id,
        frames: frames.len(),
        parallel: mean(&par, MU_LEVELS.len()),
        vacuum: mean(&vac, VACUUM_THRESHOLDS.len()),
        support_contacts: contacts,
    }
}

/// Evaluates every finished scene of `splits` with predictions from `pred` (files, or the
/// ground truth when `None`).
pub fn evaluate_dataset(
    ds: &Dataset,
    splits: &[SceneSplit],
    camera: CameraKind,
    pred: Option<&Path>,
    method: &str,
    cfg: &EvalConfig,
) -> Result<EvaluationReport> {
    use rayon::prelude::*;
    let mut reports = Vec::new();
    for &split in splits {
        let ids = ds.scene_ids(split)?;
        let scenes = ids
            .par_iter()
            .map(|&id| {
                let scene = ds.scene(id)?;
                let rec = ds.read_scene_record(id)?;
                let mut frames = Vec::new();
                for view in 0..rec.views {
                    let meta: FrameMeta = crate::io::read_json(
                        &crate::dataset::scene_dir(&ds.root, id).join(camera.name()).join("meta").join(format!("{view:04}.json")),
                    )?;
                    let p = match pred {
                        Some(dir) => read_predictions(dir, id, camera, view)?,
                        None => ground_truth_predictions(ds, id, &meta)?,
                    };
                    frames.push((meta, p));
                }
                Ok(evaluate_scene(&scene, id, &frames, cfg))
            })
            .collect::<Result<Vec<_>>>()?;
        reports.push(SplitReport::new(split, scenes, cfg));
    }
    Ok(EvaluationReport { method: method.to_string(), camera, splits: reports })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{DatasetConfig, DatasetWriter};
    use nalgebra::{Point3, Vector3};

    #[test]
    fn ground_truth_scores_high_and_noise_scores_low() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = DatasetConfig::preview();
        let (w, _) = DatasetWriter::create(dir.path(), cfg.clone(), false).unwrap();
        w.generate(&[SceneSplit::TestSeen], 1).unwrap();
        let ds = Dataset::open(dir.path()).unwrap();
        let ec = EvalConfig::default();
        let gt = evaluate_dataset(&ds, &[SceneSplit::TestSeen], cfg.cameras[0], None, "gt", &ec).unwrap();
        let par = gt.splits[0].parallel.unwrap();
        let vac = gt.splits[0].vacuum.unwrap();
        // Ceiling: with n chosen grasps all succeeding, AP = mean_k min(n, k)/k.
        let scene = ds.scene(1000).unwrap();
        let points = ScenePoints::new(&scene);
        let meta0 = ds.read_frame(1000, cfg.cameras[0], 0).unwrap().meta;
        let gt_pred = ground_truth_predictions(&ds, 1000, &meta0).unwrap();
        let pose = camera_pose(&meta0);
        let ceiling = |n: usize| 100.0 * (1..=ec.top_k).map(|k| n.min(k) as f32 / k as f32).sum::<f32>() / ec.top_k as f32;
        let world_p: Vec<ParallelGrasp> = gt_pred.parallel.unwrap().iter().map(|g| g.transformed(&pose)).collect();
        let world_v: Vec<VacuumGrasp> = gt_pred.vacuum.unwrap().iter().map(|g| g.transformed(&pose)).collect();
        let cp = ceiling(select_parallel(&points, &world_p, &ec).len());
        let cv = ceiling(select_vacuum(&points, &world_v, &ec).len());
        assert!(cp > 20.0 && par.ap_04 > 0.85 * cp, "parallel AP0.4 {} vs ceiling {cp}", par.ap_04);
        assert!(cv > 20.0 && vac.ap_04 > 0.85 * cv, "vacuum AP0.4 {} vs ceiling {cv}", vac.ap_04);
        // Grasps in mid-air 30 cm above the table fail everywhere.
        let pred_dir = dir.path().join("pred");
        let meta = ds.read_frame(1000, cfg.cameras[0], 0).unwrap().meta;
        let air = FramePredictions {
            parallel: Some(
                (0..20)
                    .map(|i| ParallelGrasp {
                        center: Point3::new(0.0, 0.0, 0.1 + 0.001 * i as f32),
                        approach: Vector3::z(),
                        angle: 0.0,
                        width: 0.05,
                        depth: 0.02,
                        score: 1.0,
                        object_id: None,
                    })
                    .collect(),
            ),
            vacuum: Some(vec![VacuumGrasp { contact: Point3::new(0.0, 0.0, 0.2), normal: -Vector3::z(), score: 1.0, object_id: None }]),
        };
        write_predictions(&pred_dir, 1000, cfg.cameras[0], 0, &air).unwrap();
        let _ = meta;
        let bad = evaluate_dataset(&ds, &[SceneSplit::TestSeen], cfg.cameras[0], Some(&pred_dir), "air", &ec).unwrap();
        assert_eq!(bad.splits[0].parallel.unwrap().ap, 0.0);
        assert!(bad.table().contains("Parallel"));
    }
}
