//! How well the gripper selector chooses each object's gripper: the model's per-point
//! selector on the simulated dataset's frames, voted per ground-truth object with the rule
//! the server uses (`switching::learned_votes`), against the object's gripper label (SPEC §4:
//! flat, non-porous objects are vacuum objects) or, for a selector trained with
//! `selector_target = "visible_seal"`, against that rule on each frame's labels.
//!
//! Grouping by the ground-truth object (not the server's clusters) measures the selector
//! alone; `multigrasp demo` measures the whole switching strategy in the cell.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use multigrasp_geometry::Point;
use multigrasp_geometry::depth::sample_indices;
use multigrasp_geometry::grasp::GripperKind;
use multigrasp_model::{InferenceEngine, ModelInput};
use multigrasp_sim::camera::CameraKind;
use multigrasp_sim::dataset::Dataset;
use multigrasp_sim::labels::sealing_objects;
use multigrasp_sim::objects::GripperClass;
use multigrasp_sim::scene::SceneSplit;
use multigrasp_train::config::SelectorTarget;
use serde::Serialize;

use crate::frame::GripperSet;
use crate::plan::InstanceDecision;
use crate::predict::views;
use crate::switching::learned_votes;

fn kind_index(g: GripperKind) -> usize {
    match g {
        GripperKind::Parallel => 0,
        GripperKind::Vacuum => 1,
    }
}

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
        let n = self.objects();
        if n == 0 { 0.0 } else { self.correct() as f64 / n as f64 }
    }
    /// Share of the objects labelled `truth` that got it; None when there are none.
    pub fn recall(&self, truth: GripperKind) -> Option<f64> {
        let row = self.confusion[kind_index(truth)];
        let n: usize = row.iter().sum();
        (n > 0).then(|| row[kind_index(truth)] as f64 / n as f64)
    }
    /// Adds one frame's decisions against the labels (`object id → labelled gripper`);
    /// decisions on objects without a label are ignored.
    pub fn add(&mut self, decisions: &[InstanceDecision], truth: &BTreeMap<u32, GripperKind>) {
        for d in decisions {
            if let Some(&t) = truth.get(&d.object_id) {
                self.confusion[kind_index(t)][kind_index(d.gripper)] += 1;
            }
        }
    }
}

/// One split's result (one object in one frame counts once).
#[derive(Clone, Debug, Serialize)]
pub struct SplitSelectorReport {
    pub split: SceneSplit,
    pub frames: usize,
    pub counts: SelectorCounts,
}

/// Runs the selector over every view of `splits` (the clouds `predict` sends, sampled as the
/// server samples them) and votes per true object.
pub fn evaluate_selector(
    engine: &InferenceEngine,
    data: &Path,
    splits: &[SceneSplit],
    camera: CameraKind,
    sample_seed: u64,
    target: SelectorTarget,
) -> Result<Vec<SplitSelectorReport>> {
    let ds = Dataset::open(data).with_context(|| format!("opening dataset {}", data.display()))?;
    let class: BTreeMap<u32, GripperKind> = ds
        .library
        .objects
        .iter()
        .map(|o| {
            let kind = match o.gripper {
                GripperClass::Parallel => GripperKind::Parallel,
                GripperClass::Vacuum => GripperKind::Vacuum,
            };
            (o.id, kind)
        })
        .collect();
    let budget = engine.config().num_points;
    let mut reports = Vec::new();
    for &split in splits {
        let mut counts = SelectorCounts::default();
        let mut frames = 0;
        for v in views(&ds, &[split], camera)? {
            let v = v?;
            if v.points.is_empty() {
                continue;
            }
            let idx = sample_indices(v.points.len(), budget, sample_seed)?;
            let points: Vec<Point> = idx.iter().map(|&i| v.points[i as usize]).collect();
            // Label value = library object id + 1.
            let instance: Vec<Option<u32>> = idx.iter().map(|&i| u32::from(v.labels[i as usize]).checked_sub(1)).collect();
            let out =
                engine.infer_batch(&[ModelInput { points: &points }]).with_context(|| format!("scene {} view {}", v.scene, v.view))?;
            let Some(out) = out.first() else { continue };
            let mut sizes: BTreeMap<u32, u32> = BTreeMap::new();
            for id in instance.iter().flatten() {
                *sizes.entry(*id).or_default() += 1;
            }
            let seal;
            let truth = match target {
                SelectorTarget::ObjectClass => &class,
                SelectorTarget::VisibleSeal => {
                    seal = visible_seal_truth(&ds, v.scene, camera, v.view)?;
                    &seal
                }
            };
            counts.add(&learned_votes(&instance, &out.selector, GripperSet::BOTH, &sizes), truth);
            frames += 1;
        }
        reports.push(SplitSelectorReport { split, frames, counts });
    }
    Ok(reports)
}

/// Each object's gripper in one frame under the visible-seal rule (the trainer's target).
fn visible_seal_truth(ds: &Dataset, scene: u32, camera: CameraKind, view: usize) -> Result<BTreeMap<u32, GripperKind>> {
    let tf = ds.training_frame(scene, camera, view).with_context(|| format!("labels of scene {scene} view {view}"))?;
    let sealing = sealing_objects(&tf.object_id, &tf.vacuum_graspness);
    let mut truth = BTreeMap::new();
    for &o in &tf.object_id {
        if let Ok(id) = u32::try_from(o) {
            truth.entry(id).or_insert_with(|| if sealing.contains(&o) { GripperKind::Vacuum } else { GripperKind::Parallel });
        }
    }
    Ok(truth)
}

/// A Markdown table of the reports.
pub fn table(reports: &[SplitSelectorReport]) -> String {
    let mut s = String::from("| split | frames | object views | accuracy | parallel recall | vacuum recall |\n|---|---|---|---|---|---|\n");
    let pct = |x: Option<f64>| x.map_or_else(|| "–".to_string(), |x| format!("{:.1} %", 100.0 * x));
    for r in reports {
        let c = &r.counts;
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} |\n",
            r.split.name(),
            r.frames,
            c.objects(),
            pct(Some(c.accuracy())),
            pct(c.recall(GripperKind::Parallel)),
            pct(c.recall(GripperKind::Vacuum))
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use GripperKind::{Parallel, Vacuum};

    fn decision(object_id: u32, gripper: GripperKind) -> InstanceDecision {
        InstanceDecision { object_id, gripper, num_points: 10, confidence: 1.0, fallback: false }
    }

    #[test]
    fn confusion_and_rates_hand_computed() {
        let truth = BTreeMap::from([(0, Parallel), (1, Vacuum), (2, Vacuum), (3, Parallel)]);
        let mut c = SelectorCounts::default();
        c.add(
            &[
                decision(0, Parallel), // parallel → parallel
                decision(1, Vacuum),   // vacuum → vacuum
                decision(2, Parallel), // vacuum → parallel
                decision(3, Vacuum),   // parallel → vacuum
                decision(9, Vacuum),   // unlabelled: ignored
            ],
            &truth,
        );
        assert_eq!(c.confusion, [[1, 1], [1, 1]]);
        assert_eq!((c.objects(), c.correct()), (4, 2));
        assert!((c.accuracy() - 0.5).abs() < 1e-12);
        assert_eq!(c.recall(Vacuum), Some(0.5));
        assert_eq!(SelectorCounts::default().accuracy(), 0.0);
        assert_eq!(SelectorCounts::default().recall(Parallel), None);
    }

    #[test]
    fn votes_follow_the_serving_rule() {
        // Object 5: two vacuum points, one parallel → vacuum; object 6: parallel.
        let instance = [Some(5), Some(5), Some(5), Some(6), None];
        let selector = [[0.1, 0.2, 0.7], [0.1, 0.3, 0.6], [0.1, 0.8, 0.1], [0.2, 0.5, 0.3], [0.9, 0.05, 0.05]];
        let sizes = BTreeMap::from([(5, 3), (6, 1)]);
        let d = learned_votes(&instance, &selector, GripperSet::BOTH, &sizes);
        let mut c = SelectorCounts::default();
        c.add(&d, &BTreeMap::from([(5, Vacuum), (6, Parallel)]));
        assert_eq!(c.confusion, [[1, 0], [0, 1]]);
    }
}
