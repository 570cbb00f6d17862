//! The switching strategy (SPEC §3): which gripper picks each object instance, and the
//! resulting pick list.

use std::collections::BTreeMap;

use multigrasp_geometry::grasp::{GripperKind, ParallelGrasp, VacuumGrasp};
// The selector's classes in the model's output order: the model crate's constants.
use multigrasp_model::config::{SELECTOR_BACKGROUND, SELECTOR_CLASSES, SELECTOR_PARALLEL, SELECTOR_VACUUM};

use crate::frame::{GripperSet, SwitchingPolicy};
use crate::plan::{InstanceDecision, Pick, Switching};

/// Everything the switching strategy looks at for one frame.
pub struct SwitchingInput<'a> {
    pub policy: SwitchingPolicy,
    pub grippers: GripperSet,
    /// Post-processed grasps of each gripper (object ids set where known).
    pub parallel: &'a [ParallelGrasp],
    pub vacuum: &'a [VacuumGrasp],
    /// Instance of each used point.
    pub instance: &'a [Option<u32>],
    /// Per-point selector probabilities (background, parallel, vacuum); needed by `Learned`.
    pub selector: Option<&'a [[f32; 3]]>,
    /// Longest pick list returned.
    pub max_picks: usize,
}

/// Decides per instance and ranks the picks. `Learned` without selector probabilities
/// falls back to `ZScore` (callers refuse such requests earlier; this keeps the function
/// total).
pub fn decide(input: &SwitchingInput<'_>) -> Switching {
    let mut points_per_instance: BTreeMap<u32, u32> = BTreeMap::new();
    for id in input.instance.iter().flatten() {
        *points_per_instance.entry(*id).or_default() += 1;
    }
    let policy = match (input.policy, input.selector) {
        (SwitchingPolicy::Learned, None) => SwitchingPolicy::ZScore,
        (p, _) => p,
    };
    let z = ZScores::new(input.parallel, input.vacuum);
    let instances: Vec<InstanceDecision> = match policy {
        SwitchingPolicy::None => Vec::new(),
        SwitchingPolicy::Learned => {
            let selector = input.selector.unwrap_or(&[]);
            let votes = learned_votes(input.instance, selector, input.grippers, &points_per_instance);
            fall_back_where_no_grasp(votes, input.parallel, input.vacuum)
        }
        SwitchingPolicy::ZScore => zscore_choice(input, &z, &points_per_instance),
    };
    // Per instance: the gripper whose grasps are kept, and whether it is the selector's
    // second choice (those picks rank after every first choice).
    let chosen: BTreeMap<u32, (GripperKind, bool)> = instances.iter().map(|d| (d.object_id, (d.gripper, d.fallback))).collect();
    // Sort key: (second choice, score), first choices and higher scores first.
    let mut picks: Vec<((bool, f32), Pick)> = Vec::new();
    let keep = |gripper: GripperKind, object: Option<u32>| match policy {
        SwitchingPolicy::None => Some(false),
        _ => object.and_then(|id| chosen.get(&id)).filter(|(g, _)| *g == gripper).map(|&(_, fallback)| fallback),
    };
    for g in input.parallel {
        if let Some(fallback) = keep(GripperKind::Parallel, g.object_id) {
            let key = if policy == SwitchingPolicy::ZScore { z.parallel(g.score) } else { g.score };
            picks.push(((fallback, key), Pick::Parallel(*g)));
        }
    }
    for g in input.vacuum {
        if let Some(fallback) = keep(GripperKind::Vacuum, g.object_id) {
            let key = if policy == SwitchingPolicy::ZScore { z.vacuum(g.score) } else { g.score };
            picks.push(((fallback, key), Pick::Vacuum(*g)));
        }
    }
    picks.sort_by(|a, b| a.0.0.cmp(&b.0.0).then(b.0.1.total_cmp(&a.0.1)));
    picks.truncate(input.max_picks);
    Switching { policy, instances, ranked_picks: picks.into_iter().map(|(_, p)| p).collect() }
}

/// Per-frame normalisation of each gripper's scores.
struct ZScores {
    parallel: (f32, f32),
    vacuum: (f32, f32),
}

impl ZScores {
    fn new(parallel: &[ParallelGrasp], vacuum: &[VacuumGrasp]) -> Self {
        ZScores { parallel: mean_std(parallel.iter().map(|g| g.score)), vacuum: mean_std(vacuum.iter().map(|g| g.score)) }
    }
    fn parallel(&self, s: f32) -> f32 {
        normalise(s, self.parallel)
    }
    fn vacuum(&self, s: f32) -> f32 {
        normalise(s, self.vacuum)
    }
}

fn mean_std(scores: impl Iterator<Item = f32>) -> (f32, f32) {
    let v: Vec<f32> = scores.collect();
    if v.is_empty() {
        return (0.0, 0.0);
    }
    let n = v.len() as f32;
    let mean = v.iter().sum::<f32>() / n;
    let var = v.iter().map(|s| (s - mean) * (s - mean)).sum::<f32>() / n;
    (mean, var.sqrt())
}

fn normalise(s: f32, (mean, std): (f32, f32)) -> f32 {
    if std > f32::EPSILON { (s - mean) / std } else { 0.0 }
}

/// Per-instance majority vote of the selector (ties by summed probability); also scored
/// offline by `selector_eval`.
pub fn learned_votes(
    instance: &[Option<u32>],
    selector: &[[f32; 3]],
    grippers: GripperSet,
    points_per_instance: &BTreeMap<u32, u32>,
) -> Vec<InstanceDecision> {
    // Per instance: votes and summed probabilities for (parallel, vacuum).
    let mut votes: BTreeMap<u32, ([u32; 2], [f32; 2])> = BTreeMap::new();
    for (id, probs) in instance.iter().zip(selector) {
        let Some(id) = id else { continue };
        let entry = votes.entry(*id).or_default();
        entry.1[0] += probs[SELECTOR_PARALLEL];
        entry.1[1] += probs[SELECTOR_VACUUM];
        let best = (0..SELECTOR_CLASSES).max_by(|&a, &b| probs[a].total_cmp(&probs[b])).unwrap_or(SELECTOR_BACKGROUND);
        match best {
            SELECTOR_PARALLEL => entry.0[0] += 1,
            SELECTOR_VACUUM => entry.0[1] += 1,
            _ => {}
        }
    }
    votes
        .into_iter()
        .map(|(id, (count, mass))| {
            let (gripper, confidence) = match (grippers.parallel, grippers.vacuum) {
                (true, false) => (GripperKind::Parallel, 1.0),
                (false, true) => (GripperKind::Vacuum, 1.0),
                _ => {
                    let total = count[0] + count[1];
                    let parallel_wins = if count[0] != count[1] { count[0] > count[1] } else { mass[0] >= mass[1] };
                    let share = if total > 0 { count[if parallel_wins { 0 } else { 1 }] as f32 / total as f32 } else { 0.5 };
                    (if parallel_wins { GripperKind::Parallel } else { GripperKind::Vacuum }, share)
                }
            };
            InstanceDecision {
                object_id: id,
                gripper,
                num_points: points_per_instance.get(&id).copied().unwrap_or(0),
                confidence,
                fallback: false,
            }
        })
        .collect()
}

/// The selector's gripper for an instance, or the other one when post-processing (NMS,
/// collision check, cup seal fit) left the chosen gripper no grasp on it and the other
/// has some: otherwise the instance would get no pick at all. The decision then says
/// `fallback` and its confidence is the other gripper's share of the vote.
fn fall_back_where_no_grasp(votes: Vec<InstanceDecision>, parallel: &[ParallelGrasp], vacuum: &[VacuumGrasp]) -> Vec<InstanceDecision> {
    let has = |gripper: GripperKind, id: u32| match gripper {
        GripperKind::Parallel => parallel.iter().any(|g| g.object_id == Some(id)),
        GripperKind::Vacuum => vacuum.iter().any(|g| g.object_id == Some(id)),
    };
    votes
        .into_iter()
        .map(|d| {
            let other = match d.gripper {
                GripperKind::Parallel => GripperKind::Vacuum,
                GripperKind::Vacuum => GripperKind::Parallel,
            };
            if !has(d.gripper, d.object_id) && has(other, d.object_id) {
                InstanceDecision { gripper: other, confidence: 1.0 - d.confidence, fallback: true, ..d }
            } else {
                d
            }
        })
        .collect()
}

fn zscore_choice(input: &SwitchingInput<'_>, z: &ZScores, points_per_instance: &BTreeMap<u32, u32>) -> Vec<InstanceDecision> {
    // Best z-score per instance and gripper.
    let mut best: BTreeMap<u32, [Option<f32>; 2]> = BTreeMap::new();
    let mut offer = |id: Option<u32>, slot: usize, zs: f32| {
        if let Some(id) = id {
            let e = best.entry(id).or_default();
            e[slot] = Some(e[slot].map_or(zs, |b| b.max(zs)));
        }
    };
    for g in input.parallel {
        offer(g.object_id, 0, z.parallel(g.score));
    }
    for g in input.vacuum {
        offer(g.object_id, 1, z.vacuum(g.score));
    }
    best.into_iter()
        .filter_map(|(id, [p, v])| {
            let (gripper, confidence) = match (p, v) {
                (Some(p), Some(v)) => {
                    let margin = (p - v).abs();
                    let g = if p >= v { GripperKind::Parallel } else { GripperKind::Vacuum };
                    (g, margin / (1.0 + margin))
                }
                (Some(_), None) => (GripperKind::Parallel, 1.0),
                (None, Some(_)) => (GripperKind::Vacuum, 1.0),
                (None, None) => return None,
            };
            Some(InstanceDecision {
                object_id: id,
                gripper,
                num_points: points_per_instance.get(&id).copied().unwrap_or(0),
                confidence,
                fallback: false,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use multigrasp_geometry::nalgebra::{Point3, Vector3};

    fn pg(object: u32, score: f32) -> ParallelGrasp {
        ParallelGrasp {
            center: Point3::new(0.0, 0.0, 0.5),
            approach: Vector3::z(),
            angle: 0.0,
            width: 0.05,
            depth: 0.02,
            score,
            object_id: Some(object),
        }
    }
    fn vg(object: u32, score: f32) -> VacuumGrasp {
        VacuumGrasp { contact: Point3::new(0.0, 0.0, 0.5), normal: -Vector3::z(), score, object_id: Some(object) }
    }

    fn input<'a>(
        policy: SwitchingPolicy,
        parallel: &'a [ParallelGrasp],
        vacuum: &'a [VacuumGrasp],
        instance: &'a [Option<u32>],
        selector: Option<&'a [[f32; 3]]>,
    ) -> SwitchingInput<'a> {
        SwitchingInput { policy, grippers: GripperSet::BOTH, parallel, vacuum, instance, selector, max_picks: 100 }
    }

    #[test]
    fn learned_majority_vote_per_instance() {
        let instance = [Some(0), Some(0), Some(0), Some(1), Some(1), None];
        let selector = [
            [0.1, 0.8, 0.1], // parallel
            [0.1, 0.7, 0.2], // parallel
            [0.1, 0.2, 0.7], // vacuum
            [0.1, 0.2, 0.7], // vacuum
            [0.8, 0.1, 0.1], // background: no vote
            [0.0, 1.0, 0.0], // not an instance
        ];
        let p = [pg(0, 0.3), pg(1, 0.9)];
        let v = [vg(0, 0.95), vg(1, 0.2)];
        let s = decide(&input(SwitchingPolicy::Learned, &p, &v, &instance, Some(&selector)));
        assert_eq!(s.instances.len(), 2);
        assert_eq!(s.instances[0].gripper, GripperKind::Parallel);
        assert!((s.instances[0].confidence - 2.0 / 3.0).abs() < 1e-6);
        assert_eq!(s.instances[0].num_points, 3);
        assert_eq!(s.instances[1].gripper, GripperKind::Vacuum);
        // Only the chosen gripper's grasps remain, best score first.
        let picks: Vec<(GripperKind, f32)> = s.ranked_picks.iter().map(|p| (p.gripper(), p.score())).collect();
        assert_eq!(picks, vec![(GripperKind::Parallel, 0.3), (GripperKind::Vacuum, 0.2)]);
    }

    #[test]
    fn learned_falls_back_to_the_other_gripper_where_the_chosen_one_has_no_grasp() {
        // Both instances vote vacuum; post-processing left a cup grasp on instance 0 only.
        let instance = [Some(0), Some(0), Some(1), Some(1)];
        let selector = [[0.1, 0.2, 0.7], [0.1, 0.2, 0.7], [0.1, 0.3, 0.6], [0.1, 0.5, 0.4]];
        let p = [pg(0, 0.9), pg(1, 0.95)];
        let v = [vg(0, 0.4)];
        let s = decide(&input(SwitchingPolicy::Learned, &p, &v, &instance, Some(&selector)));
        assert_eq!((s.instances[0].gripper, s.instances[0].fallback), (GripperKind::Vacuum, false));
        assert_eq!((s.instances[1].gripper, s.instances[1].fallback), (GripperKind::Parallel, true));
        // Instance 1 voted vacuum by mass on a 1 : 1 tie: the jaws have the other share.
        assert!((s.instances[1].confidence - 0.5).abs() < 1e-6);
        // The fallback pick ranks after every first choice, whatever its score.
        let picks: Vec<(GripperKind, f32)> = s.ranked_picks.iter().map(|p| (p.gripper(), p.score())).collect();
        assert_eq!(picks, vec![(GripperKind::Vacuum, 0.4), (GripperKind::Parallel, 0.95)]);
        // With neither gripper's grasp on an instance there is nothing to fall back to.
        let s = decide(&input(SwitchingPolicy::Learned, &[], &v, &instance, Some(&selector)));
        assert_eq!((s.instances[1].gripper, s.instances[1].fallback), (GripperKind::Vacuum, false));
        assert_eq!(s.ranked_picks.len(), 1);
    }

    #[test]
    fn zscore_compares_normalised_scores() {
        // Parallel scores 0.2, 0.4 (mean 0.3, std 0.1); vacuum 0.6, 0.9 (mean 0.75, std 0.15).
        let p = [pg(0, 0.4), pg(1, 0.2)];
        let v = [vg(0, 0.6), vg(1, 0.9)];
        let instance = [Some(0), Some(1)];
        let s = decide(&input(SwitchingPolicy::ZScore, &p, &v, &instance, None));
        // Object 0: parallel z = +1 vs vacuum z = -1 → parallel, although 0.4 < 0.6.
        assert_eq!(s.instances[0].gripper, GripperKind::Parallel);
        assert!((s.instances[0].confidence - 2.0 / 3.0).abs() < 1e-5);
        // Object 1: parallel z = -1 vs vacuum z = +1 → vacuum.
        assert_eq!(s.instances[1].gripper, GripperKind::Vacuum);
        assert_eq!(s.ranked_picks.len(), 2);
    }

    #[test]
    fn none_keeps_every_grasp_by_raw_score() {
        let p = [pg(0, 0.4)];
        let v = [vg(0, 0.6), vg(1, 0.1)];
        let s = decide(&input(SwitchingPolicy::None, &p, &v, &[], None));
        assert!(s.instances.is_empty());
        let scores: Vec<f32> = s.ranked_picks.iter().map(|p| p.score()).collect();
        assert_eq!(scores, vec![0.6, 0.4, 0.1]);
        assert_eq!(s.recommended().map(|p| p.gripper()), Some(GripperKind::Vacuum));
    }

    #[test]
    fn learned_without_selector_falls_back_to_zscore() {
        let s = decide(&input(SwitchingPolicy::Learned, &[pg(0, 0.5)], &[], &[Some(0)], None));
        assert_eq!(s.policy, SwitchingPolicy::ZScore);
        assert_eq!(s.instances[0].gripper, GripperKind::Parallel);
    }
}
