//! The paper's real-robot metrics (R_object, R_grasp, R_mix, R_seen) plus tool changes,
//! cycle time and picks per hour, per scene and summed over a scene set.
use serde::{Deserialize, Serialize};

/// One scene's counts.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SceneCounts {
    /// Objects on the table at the start.
    pub objects: u32,
    /// Objects that ended in the bin.
    pub cleared: u32,
    /// Grasps attempted (every executed pick, failed or not).
    pub grasps: u32,
    pub successful_grasps: u32,
    /// Grasps whose object was eventually cleared (R_mix's numerator).
    pub grasps_on_cleared: u32,
    /// Objects some planned grasp lay on, in any frame of the trial.
    pub detected: u32,
    pub tool_changes: u32,
    /// Controller time (motion, grippers, tool changes, captures) plus planning time, s.
    pub cycle_time_s: f64,
}

/// Sums over scenes and the ratios of Table III.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub scenes: u32,
    pub totals: SceneCounts,
    pub r_object: f64,
    pub r_grasp: f64,
    /// Grasps per cleared object (lower is better); NaN-free: 0 when nothing was cleared.
    pub r_mix: f64,
    pub r_seen: f64,
    pub picks_per_hour: f64,
    /// Mean cycle time per attempted grasp, s.
    pub seconds_per_grasp: f64,
}

fn ratio(a: f64, b: f64) -> f64 {
    if b > 0.0 { a / b } else { 0.0 }
}

pub fn summarize(scenes: &[SceneCounts]) -> Summary {
    let mut t = SceneCounts::default();
    for s in scenes {
        t.objects += s.objects;
        t.cleared += s.cleared;
        t.grasps += s.grasps;
        t.successful_grasps += s.successful_grasps;
        t.grasps_on_cleared += s.grasps_on_cleared;
        t.detected += s.detected;
        t.tool_changes += s.tool_changes;
        t.cycle_time_s += s.cycle_time_s;
    }
    Summary {
        scenes: scenes.len() as u32,
        r_object: ratio(t.cleared as f64, t.objects as f64),
        r_grasp: ratio(t.successful_grasps as f64, t.grasps as f64),
        r_mix: ratio(t.grasps_on_cleared as f64, t.cleared as f64),
        r_seen: ratio(t.detected as f64, t.objects as f64),
        picks_per_hour: ratio(t.successful_grasps as f64 * 3600.0, t.cycle_time_s),
        seconds_per_grasp: ratio(t.cycle_time_s, t.grasps as f64),
        totals: t,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ratios_match_hand_computation() {
        // Scene A: 6 objects, 5 cleared with 7 grasps (5 good; 6 of the 7 on cleared objects),
        // 6 detected, 2 tool changes, 70 s. Scene B: 5 objects, 4 cleared with 5 grasps
        // (4 good, all 5 on cleared objects), 5 detected, 1 change, 50 s.
        let a = SceneCounts {
            objects: 6,
            cleared: 5,
            grasps: 7,
            successful_grasps: 5,
            grasps_on_cleared: 6,
            detected: 6,
            tool_changes: 2,
            cycle_time_s: 70.0,
        };
        let b = SceneCounts {
            objects: 5,
            cleared: 4,
            grasps: 5,
            successful_grasps: 4,
            grasps_on_cleared: 5,
            detected: 5,
            tool_changes: 1,
            cycle_time_s: 50.0,
        };
        let s = summarize(&[a, b]);
        assert_eq!(s.totals.objects, 11);
        assert!((s.r_object - 9.0 / 11.0).abs() < 1e-12);
        assert!((s.r_grasp - 9.0 / 12.0).abs() < 1e-12);
        assert!((s.r_mix - 11.0 / 9.0).abs() < 1e-12);
        assert!((s.r_seen - 1.0).abs() < 1e-12);
        // 9 picks in 120 s → 270 per hour; 10 s per grasp.
        assert!((s.picks_per_hour - 270.0).abs() < 1e-9);
        assert!((s.seconds_per_grasp - 10.0).abs() < 1e-12);
        assert_eq!(s.totals.tool_changes, 3);
        let empty = summarize(&[]);
        assert_eq!((empty.r_object, empty.r_mix, empty.picks_per_hour), (0.0, 0.0, 0.0));
    }
}
