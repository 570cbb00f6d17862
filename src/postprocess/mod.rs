//! Grasp post-processing shared by every planner: score filter, model-free collision check,
//! support and free-space safety, NMS, top-k, object assignment, the switching strategy and
//! the per-point switching mask.

mod collision;
mod safety;
mod seal;
mod support;

use multigrasp_geometry::Point;
use multigrasp_geometry::grasp::{ParallelGrasp, VacuumGrasp};
use multigrasp_geometry::gripper::GripperGeometry;
use multigrasp_geometry::nms;
use serde::{Deserialize, Serialize};

use crate::frame::{Frame, SwitchingPolicy};
use crate::plan::{EventSink, GraspMaps, PlanOutcome, SafetyReport, StageEvent, StageTimings, Switching};
use crate::switching::{SwitchingInput, decide};
use collision::CollisionDetector;
pub use collision::{CollisionCloud, CollisionConfig};
use safety::SafetyCheck;
pub use safety::{FreeSpaceConfig, Rejection, Rejections};
use seal::SealCheck;
pub use seal::SealCheckConfig;
pub use support::{SupportConfig, SupportSource, Supports};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PostprocessConfig {
    /// graspnetAPI NMS: translation (m) and rotation (degrees) thresholds.
    pub parallel_nms_translation_m: f32,
    pub parallel_nms_rotation_deg: f32,
    /// suctionnetAPI NMS distance, metres.
    pub vacuum_nms_translation_m: f32,
    pub collision: CollisionConfig,
    /// Model-free cup fit of vacuum grasps on the observed cloud (`seal.rs`).
    pub vacuum_seal: SealCheckConfig,
    /// The end-effectors' dimensions, read by every check here.
    pub gripper: GripperGeometry,
    /// Support surfaces (`support.rs`).
    pub support: SupportConfig,
    /// Unseen space and supports against the gripper's parts (`safety.rs`).
    pub free_space: FreeSpaceConfig,
}

impl Default for PostprocessConfig {
    fn default() -> Self {
        PostprocessConfig {
            parallel_nms_translation_m: 0.03,
            parallel_nms_rotation_deg: 30.0,
            vacuum_nms_translation_m: 0.02,
            collision: CollisionConfig::default(),
            vacuum_seal: SealCheckConfig::default(),
            gripper: GripperGeometry::default(),
            support: SupportConfig::default(),
            free_space: FreeSpaceConfig::default(),
        }
    }
}

/// `Err((field, reason))` unless `v` is finite and positive: the range check the
/// post-processing configs share.
pub(crate) fn positive(field: &'static str, v: f32) -> Result<(), (&'static str, String)> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err((field, format!("must be finite and positive, got {v}"))) }
}

impl PostprocessConfig {
    /// Checks the ranges: `Err((field, reason))` names the first bad field.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let within = |field: &'static str, v: f32, lo: f32, hi: f32| {
            if (lo..=hi).contains(&v) { Ok(()) } else { Err((field, format!("must be within [{lo}, {hi}], got {v}"))) }
        };
        positive("parallel_nms_translation_m", self.parallel_nms_translation_m)?;
        within("parallel_nms_rotation_deg", self.parallel_nms_rotation_deg, 0.0, 180.0)?;
        positive("vacuum_nms_translation_m", self.vacuum_nms_translation_m)?;
        let c = &self.collision;
        positive("collision.voxel_size_m", c.voxel_size_m)?;
        within("collision.approach_distance_m", c.approach_distance_m, 0.0, f32::MAX)?;
        within("collision.collision_threshold", c.collision_threshold, 0.0, 1.0)?;
        self.gripper.validate()?;
        self.support.validate()?;
        self.free_space.validate()?;
        self.vacuum_seal.validate(&self.gripper.cup)
    }
}

/// Raw candidates of one frame with the per-point context the planner computed.
pub struct FrameCandidates {
    /// The points the planner used (camera frame).
    pub points: Vec<Point>,
    /// Instance of each used point.
    pub instance: Vec<Option<u32>>,
    /// Per-point selector probabilities, for planners with a selector head.
    pub selector: Option<Vec<[f32; 3]>>,
    /// The frame's support surfaces (the planner found them in `points`, or the request
    /// gave them); their points carry no instance.
    pub supports: Supports,
    pub parallel: Vec<ParallelGrasp>,
    pub vacuum: Vec<VacuumGrasp>,
    /// Per-point maps, filled by the planner (objectness, graspness); the switching mask is
    /// added here. Only kept when the request asks for maps.
    pub objectness: Vec<f32>,
    pub parallel_graspness: Vec<f32>,
    pub vacuum_graspness: Vec<f32>,
}

/// Turns candidates into the frame's answer, publishing partial results on `events`.
pub fn finish(
    frame: &Frame,
    mut c: FrameCandidates,
    default_policy: SwitchingPolicy,
    config: &PostprocessConfig,
    events: &EventSink,
    timings: &mut StageTimings,
) -> PlanOutcome {
    let opts = &frame.options;
    let limit = nms::TopK { total: opts.max_grasps_per_gripper, per_object: opts.max_grasps_per_object };
    drop_support_instances(&mut c);
    let mut safety = timings.time("free_space", || SafetyCheck::new(frame, &c.points, &c.supports, config.free_space, config.gripper));
    let vacuum = if opts.grippers.vacuum {
        timed_besides_safety(timings, "vacuum_postprocess", &mut safety, |safety| keep_vacuum(frame, &mut c.vacuum, config, limit, safety))
    } else {
        Vec::new()
    };
    let parallel = if opts.grippers.parallel {
        timed_besides_safety(timings, "parallel_postprocess", &mut safety, |safety| {
            keep_parallel(frame, &c.points, &mut c.parallel, config, limit, safety)
        })
    } else {
        Vec::new()
    };
    // The free-space stage holds the check's set-up and every grasp it judged; the
    // post-processing stages above exclude it.
    if let Some((_, d)) = timings.stages.iter_mut().find(|(s, _)| *s == "free_space") {
        *d = safety.elapsed;
    }
    let safety_report = SafetyReport { parallel: safety.parallel, vacuum: safety.vacuum, ..SafetyReport::default() };
    drop(safety);
    let policy = opts.switching.unwrap_or(default_policy);
    let switching = timings.time("switching", || {
        decide(&SwitchingInput {
            policy,
            grippers: opts.grippers,
            parallel: &parallel,
            vacuum: &vacuum,
            instance: &c.instance,
            selector: c.selector.as_deref(),
            max_picks: limit.total * opts.grippers.iter().count(),
        })
    });
    let maps = opts.return_maps.then(|| grasp_maps(&mut c, &switching));
    if let Some(m) = &maps {
        events.emit(|| StageEvent::Maps(m.clone()));
    }
    if opts.grippers.vacuum {
        events.emit(|| StageEvent::Vacuum(vacuum.clone()));
    }
    if opts.grippers.parallel {
        events.emit(|| StageEvent::Parallel(parallel.clone()));
    }
    let used_points = maps.as_ref().map_or(c.points.len(), |m| m.points.len());
    PlanOutcome {
        parallel,
        vacuum,
        switching,
        maps,
        used_points,
        safety: SafetyReport { supports: c.supports, ..safety_report },
        timings: std::mem::take(timings),
    }
}

/// Support points are never an object, whatever the planner made of them.
fn drop_support_instances(c: &mut FrameCandidates) {
    if c.supports.is_empty() {
        return;
    }
    for (p, id) in c.points.iter().zip(c.instance.iter_mut()) {
        if c.supports.holds_point(p) {
            *id = None;
        }
    }
}

/// Runs a post-processing stage timed as `name`, less the time the free-space check spent
/// judging its grasps (that time is the free-space stage's).
fn timed_besides_safety<T>(
    timings: &mut StageTimings,
    name: &'static str,
    safety: &mut SafetyCheck,
    stage: impl FnOnce(&mut SafetyCheck) -> T,
) -> T {
    let start = std::time::Instant::now();
    let judged_before = safety.elapsed;
    let out = stage(safety);
    timings.stages.push((name, start.elapsed().saturating_sub(safety.elapsed - judged_before)));
    out
}

/// The vacuum grasps kept: score and approach limits, then NMS over those that pass the
/// free-space check and (when on) the seal fit.
fn keep_vacuum(
    frame: &Frame,
    candidates: &mut Vec<VacuumGrasp>,
    config: &PostprocessConfig,
    limit: nms::TopK,
    safety: &mut SafetyCheck,
) -> Vec<VacuumGrasp> {
    let opts = &frame.options;
    candidates.retain(|g| g.score >= opts.min_score && opts.approach_limit.is_none_or(|l| l.allows_vacuum(g)));
    if config.vacuum_seal.enabled && !candidates.is_empty() {
        let check = SealCheck::new(&frame.points, candidates, config.vacuum_seal, &config.gripper.cup);
        nms::nms_vacuum_accepting(candidates, config.vacuum_nms_translation_m, limit, |g| safety.accept_vacuum(g) && check.fits(g))
    } else {
        nms::nms_vacuum_accepting(candidates, config.vacuum_nms_translation_m, limit, |g| safety.accept_vacuum(g))
    }
}

/// The parallel grasps kept: score, width and approach limits, the model-free collision
/// check (against the input or the sampled cloud), then NMS over those that pass the
/// free-space check.
fn keep_parallel(
    frame: &Frame,
    sampled: &[Point],
    candidates: &mut Vec<ParallelGrasp>,
    config: &PostprocessConfig,
    limit: nms::TopK,
    safety: &mut SafetyCheck,
) -> Vec<ParallelGrasp> {
    let opts = &frame.options;
    candidates.retain(|g| g.score >= opts.min_score && g.width.is_finite() && opts.approach_limit.is_none_or(|l| l.allows_parallel(g)));
    if opts.collision_check {
        let cloud = match config.collision.cloud {
            CollisionCloud::Input => &frame.points,
            CollisionCloud::Sampled => sampled,
        };
        let detector = CollisionDetector::new(cloud, config.collision, config.gripper.jaw);
        candidates.retain(|g| !detector.collides(g));
    }
    nms::nms_parallel_accepting(candidates, config.parallel_nms_translation_m, config.parallel_nms_rotation_deg.to_radians(), limit, |g| {
        safety.accept_parallel(g)
    })
}

/// The per-point maps of a plan, taking the candidates' per-point arrays.
fn grasp_maps(c: &mut FrameCandidates, switching: &Switching) -> GraspMaps {
    let chosen: std::collections::BTreeMap<u32, _> = switching.instances.iter().map(|d| (d.object_id, d.gripper)).collect();
    let gripper = c.instance.iter().map(|id| id.and_then(|id| chosen.get(&id).copied())).collect();
    GraspMaps {
        objectness: std::mem::take(&mut c.objectness),
        parallel_graspness: std::mem::take(&mut c.parallel_graspness),
        vacuum_graspness: std::mem::take(&mut c.vacuum_graspness),
        gripper,
        support: c.supports.labels(&c.points),
        instance: std::mem::take(&mut c.instance),
        points: std::mem::take(&mut c.points),
    }
}
