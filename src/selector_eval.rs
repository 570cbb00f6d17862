//! How well the gripper selector chooses each object's gripper: the model's per-point
//! selector on the simulated dataset's frames, voted per ground-truth object with the rule
//! the server uses (`switching::learned_votes`), against the object's gripper label (SPEC §4:
//! flat, non-porous objects are vacuum objects).
//!
//! Grouping by the ground-truth object (not the server's clusters) measures the selector
//! alone; `multigrasp demo` measures the whole switching strategy in the cell.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use multigrasp_geometry::depth::sample_indices;
use multigrasp_geometry::grasp::GripperKind;
use multigrasp_model::{InferenceEngine, ModelInput};
use multigrasp_sim::camera::CameraKind;
use multigrasp_sim::dataset::Dataset;
use multigrasp_sim::scene::SceneSplit;
use serde::Serialize;

use crate::frame::GripperSet;
use crate::plan::InstanceDecision;
use crate::switching::{SELECTOR_PARALLEL, SELECTOR_VACUUM, learned_votes};

/// Object-level outcome counts: `confusion[truth][chosen]`, index 0 parallel, 1 vacuum.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct SelectorCounts {
    pub confusion: [[usize; 2]; 2],
}

impl SelectorCounts {
    pub fn objects(&self) -> usize {
        self.confusion.iter().flatten().sum()
    }
    pub fn correct(&self) -> usize {
        self.confusion[0][0] + self.confusion[1][1]
    }
    /// Share of objects given their labelled gripper (0 when there are none).
    pub fn accuracy(&self) -> f64 {
        ratio(self.correct(), self.objects())
    }
    /// Share of the objects labelled `truth` (0 parallel, 1 vacuum) that got it; None when
    /// there are none.
    pub fn recall(&self, truth: usize) -> Option<f64> {
        let n: usize = self.confusion[truth].iter().sum();
        (n > 0).then(|| ratio(self.confusion[truth][truth], n))
    }
    /// Adds one frame's decisions against the labels (`object id → label class`).
    pub fn add(&mut self, decisions: &[InstanceDecision], truth: &BTreeMap<u32, u8>) {
        for d in decisions {
            let Some(&t) = truth.get(&d.object_id) else { continue };
            let t = match t as usize {
                SELECTOR_PARALLEL => 0,
                SELECTOR_VACUUM => 1,
                _ => continue,
            };
            let chosen = match d.gripper {
                GripperKind::Parallel => 0,
                GripperKind::Vacuum => 1,
            };
            self.confusion[t][chosen] += 1;
        }
    }
}

fn ratio(a: usize, b: usize) -> f64 {
    if b == 0 { 0.0 } else { a as f64 / b as f64 }
}

/// One split's result.
#[derive(Clone, Debug, Serialize)]
pub struct SplitSelectorReport {
    pub split: SceneSplit,
    pub frames: usize,
    /// Object views (one object in one frame counts once).
    pub counts: SelectorCounts,
    pub accuracy: f64,
    pub parallel_recall: Option<f64>,
    pub vacuum_recall: Option<f64>,
}

/// The labelled gripper class of each object visible in a frame (the label is per object, so
/// any of its points gives it).
pub fn object_truth(object_id: &[i32], gripper: &[u8]) -> BTreeMap<u32, u8> {
    object_id
        .iter()
        .zip(gripper)
        .filter_map(|(&o, &g)| u32::try_from(o).ok().map(|o| (o, g)))
        .collect()
}

/// Runs the selector over every view of `splits` and votes per object.
pub fn evaluate_selector(
    engine: &InferenceEngine,
    data: &Path,
    splits: &[SceneSplit],
    camera: CameraKind,
    sample_seed: u64,
) -> Result<Vec<SplitSelectorReport>> {
    let ds = Dataset::open(data).with_context(|| format!("opening dataset {}", data.display()))?;
    let budget = engine.config().num_points;
    let mut reports = Vec::new();
    for &split in splits {
        let mut counts = SelectorCounts::default();
        let mut frames = 0;
        for scene in ds.scene_ids(split)? {
            for view in 0..ds.config.views_per_scene {
                let f = ds.training_frame(scene, camera, view)?;
                if f.points.is_empty() {
                    continue;
                }
                let idx = sample_indices(f.points.len(), budget, sample_seed)?;
                let points: Vec<_> = idx.iter().map(|&i| f.points[i as usize]).collect();
                let object_id: Vec<i32> = idx.iter().map(|&i| f.object_id[i as usize]).collect();
                let gripper: Vec<u8> = idx.iter().map(|&i| f.gripper[i as usize]).collect();
                let out = engine
                    .infer_batch(&[ModelInput { points: &points }])
                    .with_context(|| format!("scene {scene} view {view}"))?;
                let Some(out) = out.first() else { continue };
                let instance: Vec<Option<u32>> =
                    object_id.iter().map(|&o| u32::try_from(o).ok()).collect();
                let mut sizes: BTreeMap<u32, u32> = BTreeMap::new();
                for id in instance.iter().flatten() {
                    *sizes.entry(*id).or_default() += 1;
                }
                let decisions = learned_votes(&instance, &out.selector, GripperSet::BOTH, &sizes);
                counts.add(&decisions, &object_truth(&object_id, &gripper));
                frames += 1;
            }
        }
        reports.push(SplitSelectorReport {
            split,
            frames,
            counts,
            accuracy: counts.accuracy(),
            parallel_recall: counts.recall(0),
            vacuum_recall: counts.recall(1),
        });
    }
    Ok(reports)
}

/// A Markdown table of the reports.
pub fn table(reports: &[SplitSelectorReport]) -> String {
    let mut s = String::from(
        "| split | frames | object views | accuracy | parallel recall | vacuum recall |\n|---|---|---|---|---|---|\n",
    );
    let pct = |x: Option<f64>| x.map_or_else(|| "–".to_string(), |x| format!("{:.1} %", 100.0 * x));
    for r in reports {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} |\n",
            r.split.name(),
            r.frames,
            r.counts.objects(),
            pct(Some(r.accuracy)),
            pct(r.parallel_recall),
            pct(r.vacuum_recall)
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decision(object_id: u32, gripper: GripperKind) -> InstanceDecision {
        InstanceDecision { object_id, gripper, num_points: 10, confidence: 1.0 }
    }

    #[test]
    fn confusion_and_rates_hand_computed() {
        let truth = object_truth(&[-1, 0, 0, 1, 2, 3], &[0, 1, 1, 2, 2, 1]);
        assert_eq!(truth, BTreeMap::from([(0, 1), (1, 2), (2, 2), (3, 1)]));
        let mut c = SelectorCounts::default();
        c.add(
            &[
                decision(0, GripperKind::Parallel), // parallel → parallel
                decision(1, GripperKind::Vacuum),   // vacuum → vacuum
                decision(2, GripperKind::Parallel), // vacuum → parallel
                decision(3, GripperKind::Vacuum),   // parallel → vacuum
                decision(9, GripperKind::Vacuum),   // unlabelled: ignored
            ],
            &truth,
        );
        assert_eq!(c.confusion, [[1, 1], [1, 1]]);
        assert_eq!((c.objects(), c.correct()), (4, 2));
        assert!((c.accuracy() - 0.5).abs() < 1e-12);
        assert_eq!(c.recall(1), Some(0.5));
        assert_eq!(SelectorCounts::default().accuracy(), 0.0);
        assert_eq!(SelectorCounts::default().recall(0), None);
    }

    #[test]
    fn votes_follow_the_serving_rule() {
        // Object 5: two vacuum points, one parallel → vacuum; object 6: parallel.
        let instance = [Some(5), Some(5), Some(5), Some(6), None];
        let selector = [
            [0.1, 0.2, 0.7],
            [0.1, 0.3, 0.6],
            [0.1, 0.8, 0.1],
            [0.2, 0.5, 0.3],
            [0.9, 0.05, 0.05],
        ];
        let sizes = BTreeMap::from([(5, 3), (6, 1)]);
        let d = learned_votes(&instance, &selector, GripperSet::BOTH, &sizes);
        let mut c = SelectorCounts::default();
        c.add(&d, &BTreeMap::from([(5, 2), (6, 1)]));
        assert_eq!(c.confusion, [[1, 0], [0, 1]]);
    }
}
