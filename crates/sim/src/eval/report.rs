//! Per-split AP summaries and the paper's Table I layout.

use super::metric::{PrecisionTable, VACUUM_THRESHOLDS};
use super::{EvalConfig, SceneResult, SupportContacts};
use crate::camera::CameraKind;
use crate::labels::MU_LEVELS;
use crate::scene::SceneSplit;
use serde::{Deserialize, Serialize};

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
