//! Which gripper the cell may use (switching policies) and in which order it picks
//! (greedy or switch-aware).
use multigrasp_api::v1 as pb;
use serde::{Deserialize, Serialize};

use super::candidates::PickCandidate;
use crate::robot::ToolId;

/// The paper's Table III rows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Policy {
    /// Vacuum grasps only.
    VacuumOnly,
    /// Parallel grasps only.
    ParallelOnly,
    /// Per object, the gripper with the larger per-frame z-score (the server's ZSCORE).
    Zscore,
    /// Per object, the model's gripper-selector vote (the server's LEARNED).
    Learned,
}

impl Policy {
    pub const ALL: [Policy; 4] = [Policy::VacuumOnly, Policy::ParallelOnly, Policy::Zscore, Policy::Learned];

    pub fn name(self) -> &'static str {
        match self {
            Policy::VacuumOnly => "vacuum-only",
            Policy::ParallelOnly => "parallel-only",
            Policy::Zscore => "z-score",
            Policy::Learned => "learned",
        }
    }

    /// Both grippers under a switching policy.
    pub fn switches(self) -> bool {
        matches!(self, Policy::Zscore | Policy::Learned)
    }

    /// The planner request of this policy.
    pub fn plan_options(self, max_grasps_per_gripper: u32) -> pb::PlanOptions {
        let (grippers, switching) = match self {
            Policy::VacuumOnly => (vec![pb::GripperType::Vacuum as i32], pb::SwitchingPolicy::None),
            Policy::ParallelOnly => (vec![pb::GripperType::Parallel as i32], pb::SwitchingPolicy::None),
            Policy::Zscore => (Vec::new(), pb::SwitchingPolicy::Zscore),
            Policy::Learned => (Vec::new(), pb::SwitchingPolicy::Learned),
        };
        pb::PlanOptions { grippers, max_grasps_per_gripper, switching: switching as i32, ..Default::default() }
    }
}

/// Picking order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Ordering {
    /// The planner's top pick every time (the paper's protocol).
    Greedy,
    /// The best pick the mounted tool can make first; switch tools only when no object is
    /// left for it, or after failed attempts (one by default). Each object keeps the gripper its policy
    /// chose, so only the order changes.
    SwitchAware,
}

impl Ordering {
    pub fn name(self) -> &'static str {
        match self {
            Ordering::Greedy => "greedy",
            Ordering::SwitchAware => "switch-aware",
        }
    }

    /// Index of the candidate to execute (`ranked` is best first, non-empty). Switch-aware
    /// ordering follows the planner's top pick, tool change or not, once `switch_after`
    /// attempts in a row have failed (`RunnerConfig::switch_after_failures`).
    pub fn choose(self, ranked: &[PickCandidate], mounted: Option<ToolId>, consecutive_failures: u32, switch_after: u32) -> usize {
        match self {
            Ordering::Greedy => 0,
            Ordering::SwitchAware => {
                if consecutive_failures >= switch_after.max(1) {
                    return 0;
                }
                ranked.iter().position(|c| Some(c.tool) == mounted).unwrap_or(0)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Point3};

    fn cand(tool: ToolId, score: f32) -> PickCandidate {
        PickCandidate { tool, score, tcp: Isometry3::identity(), width: 0.0, object_id: 0, point: Point3::origin() }
    }

    #[test]
    fn switch_aware_keeps_the_mounted_tool_until_it_fails() {
        let ranked = [cand(ToolId::Vacuum, 0.9), cand(ToolId::Parallel, 0.5), cand(ToolId::Vacuum, 0.4)];
        assert_eq!(Ordering::Greedy.choose(&ranked, Some(ToolId::Parallel), 0, 1), 0);
        assert_eq!(Ordering::SwitchAware.choose(&ranked, Some(ToolId::Parallel), 0, 1), 1);
        assert_eq!(Ordering::SwitchAware.choose(&ranked, Some(ToolId::Vacuum), 0, 1), 0);
        assert_eq!(Ordering::SwitchAware.choose(&ranked, Some(ToolId::Parallel), 1, 1), 0);
        assert_eq!(Ordering::SwitchAware.choose(&ranked[..1], Some(ToolId::Parallel), 0, 1), 0);
        // Allowed two misses, it keeps the mounted tool after one and follows the top after two.
        assert_eq!(Ordering::SwitchAware.choose(&ranked, Some(ToolId::Parallel), 1, 2), 1);
        assert_eq!(Ordering::SwitchAware.choose(&ranked, Some(ToolId::Parallel), 2, 2), 0);
        // 0 reads as 1.
        assert_eq!(Ordering::SwitchAware.choose(&ranked, Some(ToolId::Parallel), 1, 0), 0);
        let o = Policy::VacuumOnly.plan_options(10);
        assert_eq!(o.grippers, vec![pb::GripperType::Vacuum as i32]);
        assert_eq!(Policy::Learned.plan_options(10).switching, pb::SwitchingPolicy::Learned as i32);
    }
}
