//! Precision@k × friction (parallel) or × seal·wrench threshold (vacuum) of the grasps a
//! frame offers, after NMS, nearest-object assignment and the per-object cap.

use super::EvalConfig;
use crate::grasp_physics::{ScenePoints, SuctionCupModel, execute_parallel, execute_vacuum, nearest_object};
use crate::labels::MU_LEVELS;
use crate::scene::Scene;
use multigrasp_geometry::grasp::{ParallelGrasp, VacuumGrasp};
use multigrasp_geometry::nms::{TopK, nms_parallel, nms_vacuum};
use serde::{Deserialize, Serialize};

/// Vacuum success thresholds on seal × wrench (suctionnetAPI).
pub const VACUUM_THRESHOLDS: [f32; 4] = [0.2, 0.4, 0.6, 0.8];

/// Precision@k per success level: `precision[k-1][level]`.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct PrecisionTable {
    pub precision: Vec<Vec<f32>>,
}

impl PrecisionTable {
    /// From per-grasp success flags (`ok[i][level]`) of grasps sorted by descending score;
    /// graspnetAPI divides by k even when fewer than k grasps exist.
    pub(super) fn from_successes(ok: &[Vec<bool>], top_k: usize, levels: usize) -> Self {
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
    pub(super) fn mean_with(tables: &[&PrecisionTable], top_k: usize, levels: usize) -> Self {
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

#[cfg(test)]
mod tests {
    use super::*;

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
}
