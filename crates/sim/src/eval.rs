//! AP evaluator after graspnetAPI (parallel) and suctionnetAPI (vacuum), SPEC §5, on the
//! simulated benchmark; prints the paper's Table I layout and writes JSON.
use crate::camera::CameraKind;
use crate::dataset::{Dataset, FrameMeta};
use crate::error::{Result, SimError};
use crate::grasp_physics::{GripperModel, ScenePoints, SuctionCupModel, execute_parallel, execute_vacuum, nearest_object};
use crate::labels::MU_LEVELS;
use crate::labels::{LabelConfig, ObjectLabels};
use crate::scene::{Scene, SceneObject, SceneSplit};
use multigrasp_geometry::grasp::{GRASPNET_ROW_LEN, ParallelGrasp, SUCTION_ROW_LEN, VacuumGrasp, fibonacci_views};
use multigrasp_geometry::gripper::JawGeometry;
use multigrasp_geometry::nms::{TopK, nms_parallel, nms_vacuum};
use nalgebra::{Isometry3, Matrix4};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Ground-truth candidates per object and gripper handed to the evaluator's NMS.
const GT_CANDIDATES_PER_OBJECT: usize = 200;
/// Highest μ level (1-based, μ ≤ 0.4) of the ground-truth parallel grasps.
const GT_MAX_LEVEL: u8 = 2;

/// Vacuum success thresholds on seal × wrench (suctionnetAPI).
pub const VACUUM_THRESHOLDS: [f32; 4] = [0.2, 0.4, 0.6, 0.8];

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

/// Precision@k per success level: `precision[k-1][level]`.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct PrecisionTable {
    pub precision: Vec<Vec<f32>>,
}

impl PrecisionTable {
    /// From per-grasp success flags (`ok[i][level]`) of grasps sorted by descending score;
    /// graspnetAPI divides by k even when fewer than k grasps exist.
    fn from_successes(ok: &[Vec<bool>], top_k: usize, levels: usize) -> Self {
        let mut precision = vec![vec![0.0; levels]; top_k];
        let mut hits = vec![0usize; levels];
        for (k, row) in precision.iter_mut().enumerate() {
            if let Some(g) = ok.get(k) {
                for (l, h) in hits.iter_mut().enumerate() {
                    *h += usize::from(g[l]);
                }
            }
            for (l, p) in row.iter_mut().enumerate() {
                *p = hits[l] as f32 / (k + 1) as f32;
            }
        }
        PrecisionTable { precision }
    }
    fn mean_with(tables: &[&PrecisionTable], top_k: usize, levels: usize) -> Self {
        let mut precision = vec![vec![0.0; levels]; top_k];
        for t in tables {
            for (k, row) in t.precision.iter().enumerate().take(top_k) {
                for (l, v) in row.iter().enumerate().take(levels) {
                    precision[k][l] += v / tables.len() as f32;
                }
            }
        }
        PrecisionTable { precision }
    }
    /// Mean over k and all levels, in percent.
    pub fn ap(&self) -> f32 {
        let n: usize = self.precision.iter().map(|r| r.len()).sum();
        100.0 * self.precision.iter().flatten().sum::<f32>() / n.max(1) as f32
    }
    /// Mean over k at one level, in percent.
    pub fn ap_at(&self, level: usize) -> f32 {
        100.0 * self.precision.iter().filter_map(|r| r.get(level)).sum::<f32>() / self.precision.len().max(1) as f32
    }
}

/// Keeps the best `per_object` grasps of each nearest object, then the best `top_k` overall.
fn top_per_object<T: Copy>(
    items: &[T],
    score: impl Fn(&T) -> f32,
    object: impl Fn(&T) -> Option<usize>,
    per_object: usize,
    top_k: usize,
) -> Vec<T> {
    let mut count = std::collections::HashMap::new();
    let mut out: Vec<T> = Vec::new();
    for it in items {
        let key = object(it);
        let c = count.entry(key).or_insert(0usize);
        if *c < per_object {
            *c += 1;
            out.push(*it);
        }
    }
    out.sort_by(|a, b| score(b).total_cmp(&score(a)));
    out.truncate(top_k);
    out
}

/// The grasps the parallel metric scores: NMS, nearest-object assignment, top per object,
/// top k overall (sorted by descending score).
pub fn select_parallel(points: &ScenePoints, grasps: &[ParallelGrasp], cfg: &EvalConfig) -> Vec<(ParallelGrasp, Option<usize>)> {
    let gs: Vec<ParallelGrasp> = grasps.iter().map(|g| ParallelGrasp { width: g.width.clamp(0.0, cfg.gripper.max_width), ..*g }).collect();
    let gs = nms_parallel(&gs, cfg.nms_translation, cfg.nms_rotation_deg.to_radians(), TopK::total(usize::MAX));
    let assigned: Vec<(ParallelGrasp, Option<usize>)> =
        gs.iter().map(|g| (*g, nearest_object(&points.points, &points.owners, &g.center, cfg.assign_distance))).collect();
    top_per_object(&assigned, |x| x.0.score, |x| x.1, cfg.per_object, cfg.top_k)
}

/// Evaluates parallel grasps (world frame) in a scene: precision@k × μ.
pub fn evaluate_parallel(scene: &Scene, points: &ScenePoints, grasps: &[ParallelGrasp], cfg: &EvalConfig) -> PrecisionTable {
    let chosen = select_parallel(points, grasps, cfg);
    let ok: Vec<Vec<bool>> = chosen
        .iter()
        .map(|(g, obj)| {
            if obj.is_none() {
                return vec![false; MU_LEVELS.len()];
            }
            let out = execute_parallel(scene, points, g, &cfg.gripper);
            MU_LEVELS.iter().map(|&mu| out.success_at(mu)).collect()
        })
        .collect();
    PrecisionTable::from_successes(&ok, cfg.top_k, MU_LEVELS.len())
}

/// The grasps the vacuum metric scores (as `select_parallel`).
pub fn select_vacuum(points: &ScenePoints, grasps: &[VacuumGrasp], cfg: &EvalConfig) -> Vec<(VacuumGrasp, Option<usize>)> {
    let gs = nms_vacuum(grasps, cfg.vacuum_nms_translation, TopK::total(usize::MAX));
    let assigned: Vec<(VacuumGrasp, Option<usize>)> =
        gs.iter().map(|g| (*g, nearest_object(&points.points, &points.owners, &g.contact, cfg.assign_distance))).collect();
    top_per_object(&assigned, |x| x.0.score, |x| x.1, cfg.per_object, cfg.top_k)
}

/// Evaluates vacuum grasps (world frame): precision@k × seal·wrench threshold.
pub fn evaluate_vacuum(scene: &Scene, points: &ScenePoints, grasps: &[VacuumGrasp], cfg: &EvalConfig) -> PrecisionTable {
    let chosen = select_vacuum(points, grasps, cfg);
    let ok: Vec<Vec<bool>> = chosen
        .iter()
        .map(|(g, obj)| {
            if obj.is_none() {
                return vec![false; VACUUM_THRESHOLDS.len()];
            }
            let cup = SuctionCupModel { assign_distance: cfg.assign_distance, ..cfg.cup.clone() };
            let out = execute_vacuum(scene, points, g, &cup);
            VACUUM_THRESHOLDS.iter().map(|&t| out.success_at(t)).collect()
        })
        .collect();
    PrecisionTable::from_successes(&ok, cfg.top_k, VACUUM_THRESHOLDS.len())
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

/// AP, AP_0.8 and AP_0.4 of one gripper on one split (percent).
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct ApSummary {
    pub ap: f32,
    pub ap_08: f32,
    pub ap_04: f32,
    pub scenes: usize,
}

fn summarise(results: &[&PrecisionTable], levels: usize, top_k: usize, i08: usize, i04: usize) -> Option<ApSummary> {
    if results.is_empty() {
        return None;
    }
    let t = PrecisionTable::mean_with(results, top_k, levels);
    Some(ApSummary { ap: t.ap(), ap_08: t.ap_at(i08), ap_04: t.ap_at(i04), scenes: results.len() })
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SplitReport {
    pub split: SceneSplit,
    pub parallel: Option<ApSummary>,
    pub vacuum: Option<ApSummary>,
    /// Summed over the split's scenes.
    #[serde(default)]
    pub support_contacts: SupportContacts,
    pub scenes: Vec<SceneResult>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvaluationReport {
    pub method: String,
    pub camera: CameraKind,
    pub splits: Vec<SplitReport>,
}

impl SplitReport {
    pub fn new(split: SceneSplit, scenes: Vec<SceneResult>, cfg: &EvalConfig) -> Self {
        let par: Vec<&PrecisionTable> = scenes.iter().filter_map(|s| s.parallel.as_ref()).collect();
        let vac: Vec<&PrecisionTable> = scenes.iter().filter_map(|s| s.vacuum.as_ref()).collect();
        // μ = 0.8 and 0.4 are levels 3 and 1; thresholds 0.8 and 0.4 are 3 and 1 too.
        SplitReport {
            split,
            parallel: summarise(&par, MU_LEVELS.len(), cfg.top_k, 3, 1),
            vacuum: summarise(&vac, VACUUM_THRESHOLDS.len(), cfg.top_k, 3, 1),
            support_contacts: scenes.iter().fold(SupportContacts::default(), |mut a, s| {
                a += s.support_contacts;
                a
            }),
            scenes,
        }
    }
}

impl EvaluationReport {
    /// The paper's Table I layout: per gripper, AP / AP_0.8 / AP_0.4 for seen, similar, novel.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let cell = |a: Option<ApSummary>| {
            a.map_or_else(|| "     -      -      -".to_string(), |a| format!("{:6.2} {:6.2} {:6.2}", a.ap, a.ap_08, a.ap_04))
        };
        s.push_str(&format!("Method: {}   camera: {}\n", self.method, self.camera.name()));
        s.push_str(&format!("{:<9}|{:^22}|{:^22}|{:^22}\n", "Gripper", "Seen", "Similar", "Novel"));
        s.push_str(&format!("{:<9}|{:^22}|{:^22}|{:^22}\n", "", "AP   AP0.8  AP0.4", "AP   AP0.8  AP0.4", "AP   AP0.8  AP0.4"));
        let find = |sp: SceneSplit| self.splits.iter().find(|r| r.split == sp);
        for (name, pick) in [("Parallel", 0usize), ("Vacuum", 1)] {
            let get = |sp| find(sp).and_then(|r| if pick == 0 { r.parallel } else { r.vacuum });
            s.push_str(&format!(
                "{:<9}| {} | {} | {} \n",
                name,
                cell(get(SceneSplit::TestSeen)),
                cell(get(SceneSplit::TestSimilar)),
                cell(get(SceneSplit::TestNovel))
            ));
        }
        s
    }
}

/// Reads prediction files of a frame: `<dir>/scene_XXXX/<camera>/parallel/VVVV.npy` (N×17
/// graspnetAPI rows) and `.../vacuum/VVVV.npy` (N×7 suction rows), camera frame. A missing
/// file means that gripper was not predicted.
pub fn read_predictions(dir: &Path, scene_id: u32, camera: CameraKind, view: usize) -> Result<FramePredictions> {
    let base = dir.join(format!("scene_{scene_id:04}")).join(camera.name());
    let read = |sub: &str, width: usize| -> Result<Option<Vec<Vec<f32>>>> {
        let path = base.join(sub).join(format!("{view:04}.npy"));
        if !path.exists() {
            return Ok(None);
        }
        let (shape, data) = crate::io::read_npy::<f32>(&path)?;
        if !(shape.len() == 2 && shape[1] as usize == width || shape.len() == 1 && shape[0] == 0) {
            return Err(SimError::format(&path, format!("expected (N, {width}), found {shape:?}")));
        }
        Ok(Some(data.chunks_exact(width).map(|c| c.to_vec()).collect()))
    };
    let parallel = match read("parallel", GRASPNET_ROW_LEN)? {
        Some(rows) => Some(
            rows.iter()
                .enumerate()
                .map(|(i, r)| {
                    let row: Option<&[f32; GRASPNET_ROW_LEN]> = r.as_slice().try_into().ok();
                    row.filter(|r| r.iter().all(|v| v.is_finite()))
                        .map(ParallelGrasp::from_graspnet_row)
                        .ok_or_else(|| SimError::Prediction { path: base.join("parallel"), row: i, reason: "non-finite value".into() })
                })
                .collect::<Result<Vec<_>>>()?,
        ),
        None => None,
    };
    let vacuum = match read("vacuum", SUCTION_ROW_LEN)? {
        Some(rows) => Some(
            rows.iter()
                .enumerate()
                .map(|(i, r)| {
                    let row: Option<&[f32; SUCTION_ROW_LEN]> = r.as_slice().try_into().ok();
                    let valid = |r: &&[f32; SUCTION_ROW_LEN]| r.iter().all(|v| v.is_finite()) && r[1..4].iter().any(|&v| v != 0.0);
                    row.filter(valid).map(VacuumGrasp::from_suction_row).ok_or_else(|| SimError::Prediction {
                        path: base.join("vacuum"),
                        row: i,
                        reason: "non-finite value or zero normal".into(),
                    })
                })
                .collect::<Result<Vec<_>>>()?,
        ),
        None => None,
    };
    Ok(FramePredictions { parallel, vacuum })
}

/// Writes predictions in the layout `read_predictions` reads.
pub fn write_predictions(dir: &Path, scene_id: u32, camera: CameraKind, view: usize, pred: &FramePredictions) -> Result<()> {
    let base = dir.join(format!("scene_{scene_id:04}")).join(camera.name());
    if let Some(p) = &pred.parallel {
        let rows: Vec<f32> = p.iter().flat_map(|g| g.to_graspnet_row()).collect();
        crate::io::write_npy(&base.join("parallel").join(format!("{view:04}.npy")), &[p.len() as u64, GRASPNET_ROW_LEN as u64], &rows)?;
    }
    if let Some(v) = &pred.vacuum {
        let rows: Vec<f32> = v.iter().flat_map(|g| g.to_suction_row()).collect();
        crate::io::write_npy(&base.join("vacuum").join(format!("{view:04}.npy")), &[v.len() as u64, SUCTION_ROW_LEN as u64], &rows)?;
    }
    Ok(())
}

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
            center: labels.points[p],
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
        .map(|((p, n), &q)| VacuumGrasp { contact: obj.pose * p, normal: obj.pose.rotation * n, score: q, object_id: None })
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
    use multigrasp_geometry::grasp::viewpoint_to_matrix;
    use nalgebra::{Point3, Vector3};

    #[test]
    fn precision_divides_by_k_like_graspnet() {
        // Two grasps: the first succeeds at the top level only, the second at both.
        let ok = vec![vec![false, true], vec![true, true]];
        let t = PrecisionTable::from_successes(&ok, 4, 2);
        assert_eq!(t.precision[0], vec![0.0, 1.0]);
        assert_eq!(t.precision[1], vec![0.5, 1.0]);
        assert_eq!(t.precision[3], vec![0.25, 0.5]);
        assert!((t.ap_at(1) - 100.0 * (1.0 + 1.0 + 2.0 / 3.0 + 0.5) / 4.0).abs() < 1e-4);
    }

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
            points: vec![Point3::new(0.0, 0.0, 0.01), Point3::new(0.02, 0.0, 0.01)],
            scores,
            widths,
            vacuum_points: vec![Point3::new(0.0, 0.0, 0.02), Point3::new(0.01, 0.0, 0.02), Point3::new(0.02, 0.0, 0.02)],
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
