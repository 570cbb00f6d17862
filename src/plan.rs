//! What a planner produces for one frame, in domain types (no proto, no tensors).

use std::time::{Duration, Instant};

use multigrasp_geometry::Point;
use multigrasp_geometry::grasp::{GripperKind, ParallelGrasp, VacuumGrasp};
use multigrasp_geometry::render::PointClass;
use tokio::sync::mpsc::UnboundedSender;

use crate::frame::SwitchingPolicy;
use crate::postprocess::{Rejections, Supports};

/// Per-point maps over the points the planner used.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GraspMaps {
    pub points: Vec<Point>,
    pub objectness: Vec<f32>,
    pub parallel_graspness: Vec<f32>,
    pub vacuum_graspness: Vec<f32>,
    /// Switching mask: the gripper chosen for the point's object, `None` for background.
    pub gripper: Vec<Option<GripperKind>>,
    pub instance: Vec<Option<u32>>,
    /// The support each point belongs to (index into `SafetyReport::supports`), if any.
    pub support: Vec<Option<u8>>,
}

impl GraspMaps {
    /// Each point with what a picture draws it as: a support, an object by the gripper the
    /// switching mask gives it, or neither.
    pub fn classified_points(&self) -> Vec<(Point, PointClass)> {
        self.points
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let class = match (self.support.get(i).copied().flatten(), self.gripper.get(i).copied().flatten()) {
                    (Some(_), _) => PointClass::Support,
                    (None, Some(g)) => PointClass::Object(g),
                    (None, None) => PointClass::Other,
                };
                (*p, class)
            })
            .collect()
    }
}

/// The gripper chosen for one object instance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InstanceDecision {
    pub object_id: u32,
    pub gripper: GripperKind,
    pub num_points: u32,
    /// Share of the vote for `gripper` (learned) or a margin-derived confidence in [0, 1].
    pub confidence: f32,
    /// Learned: the selector voted for the other gripper, which post-processing left no
    /// grasp on this instance; its picks rank after every first choice.
    pub fallback: bool,
}

/// One executable grasp of either gripper.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pick {
    Parallel(ParallelGrasp),
    Vacuum(VacuumGrasp),
}

impl Pick {
    pub fn gripper(&self) -> GripperKind {
        match self {
            Pick::Parallel(_) => GripperKind::Parallel,
            Pick::Vacuum(_) => GripperKind::Vacuum,
        }
    }

    pub fn score(&self) -> f32 {
        match self {
            Pick::Parallel(g) => g.score,
            Pick::Vacuum(g) => g.score,
        }
    }

    pub fn object_id(&self) -> Option<u32> {
        match self {
            Pick::Parallel(g) => g.object_id,
            Pick::Vacuum(g) => g.object_id,
        }
    }
}

/// Result of the switching strategy.
#[derive(Clone, Debug, PartialEq)]
pub struct Switching {
    pub policy: SwitchingPolicy,
    pub instances: Vec<InstanceDecision>,
    /// Grasps of the chosen gripper on each object, best first; `ranked_picks[0]` is the
    /// recommended next pick.
    pub ranked_picks: Vec<Pick>,
}

impl Switching {
    pub fn recommended(&self) -> Option<&Pick> {
        self.ranked_picks.first()
    }
}

/// Compute time of each named stage, in execution order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StageTimings {
    pub stages: Vec<(&'static str, Duration)>,
}

impl StageTimings {
    /// Runs `f`, recording its wall time under `stage`.
    pub fn time<T>(&mut self, stage: &'static str, f: impl FnOnce() -> T) -> T {
        let start = Instant::now();
        let out = f();
        self.stages.push((stage, start.elapsed()));
        out
    }

    pub fn total(&self) -> Duration {
        self.stages.iter().map(|(_, d)| *d).sum()
    }
}

/// The full answer for one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanOutcome {
    /// Best first, after NMS, collision check, min_score and top-k.
    pub parallel: Vec<ParallelGrasp>,
    pub vacuum: Vec<VacuumGrasp>,
    pub switching: Switching,
    pub maps: Option<GraspMaps>,
    /// Points the planner used (after crop and sampling).
    pub used_points: usize,
    /// The supports used and the grasps the safety checks rejected.
    pub safety: SafetyReport,
    pub timings: StageTimings,
}

/// What the model-free safety checks used and did for one frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SafetyReport {
    pub supports: Supports,
    pub parallel: Rejections,
    pub vacuum: Rejections,
}

/// Partial results a planner publishes as soon as they are ready (for the streaming `Plan`
/// call). Planners publish in the order maps, vacuum, parallel; the final `PlanOutcome`
/// still carries everything.
#[derive(Clone, Debug)]
pub enum StageEvent {
    Maps(GraspMaps),
    Vacuum(Vec<VacuumGrasp>),
    Parallel(Vec<ParallelGrasp>),
}

/// Where a planner publishes `StageEvent`s; a disabled sink drops them.
#[derive(Clone, Debug, Default)]
pub struct EventSink(Option<UnboundedSender<StageEvent>>);

impl EventSink {
    pub fn new(tx: UnboundedSender<StageEvent>) -> Self {
        EventSink(Some(tx))
    }

    pub fn disabled() -> Self {
        EventSink(None)
    }

    pub fn is_enabled(&self) -> bool {
        self.0.as_ref().is_some_and(|tx| !tx.is_closed())
    }

    /// Publishes `make()`; the event is only built when someone listens.
    pub fn emit(&self, make: impl FnOnce() -> StageEvent) {
        if let Some(tx) = &self.0
            && !tx.is_closed()
        {
            // The receiver may go away between the check and the send: nothing to do then.
            let _ = tx.send(make());
        }
    }
}
