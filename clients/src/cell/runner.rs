//! The clear-the-table protocol of the paper's real-robot experiment: capture, plan, execute
//! the best pick, re-capture, until the planner finds nothing to pick or three consecutive
//! attempts fail.
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use multigrasp_geometry::gripper::GripperGeometry;
use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use serde::{Deserialize, Serialize};

use super::candidates::{PickCandidate, crop_to_workspace, from_grasp, nearest_equivalent};
use super::layout::{CellLayout, ParallelJaws};
use super::policy::{Ordering, Policy};
use super::{CellError, PlanSource};
use crate::robot::*;

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunnerConfig {
    /// The protocol stops after this many failed attempts in a row (the paper: three).
    pub max_consecutive_failures: u32,
    /// Safety net against a planner that keeps proposing: stop after this many attempts.
    pub max_attempts: u32,
    pub max_grasps_per_gripper: u32,
    /// Asked of the planner per object instance and gripper (`PlanOptions.
    /// max_grasps_per_object`; 0: no cap), so the list holds grasps on several parts: one
    /// large part (a flat pack takes a cup grasp every 2 cm) would otherwise fill it, and
    /// after misses on that part the cell would have nothing else to try.
    #[serde(default)]
    pub max_grasps_per_object: u32,
    /// Closing force of the parallel gripper, N.
    pub grip_force: f64,
    /// The fingers open this much wider than the planned width before closing, m.
    pub open_margin: f64,
    /// Largest finger opening, m.
    pub max_opening: f64,
    /// A candidate within this distance (m) and angle (rad) of a grasp that already failed
    /// in this trial is passed over. On a real table a failed grasp nudges the object and
    /// the next frame plans differently; the simulated world leaves a missed object where it
    /// was, so without this the protocol would repeat one bad grasp three times. `None`
    /// follows the paper's protocol literally. Default: one cup diameter and 20°, so a
    /// retry lands on another surface patch.
    pub avoid_failed: Option<(f64, f64)>,
    /// After a failed pick under a switching policy, the next attempt uses the other tool on
    /// the same object (its best grasp within this distance, m, of the failed one) when the
    /// planner has one, once per miss (a failed fallback does not switch back); `None` (the
    /// default) follows the paper's protocol. What a camera cannot see decides many misses
    /// (a porous part will not seal, a slippery one slides out of the fingers), and the
    /// other tool often takes the part the first could not.
    pub tool_fallback: Option<f64>,
    /// Ask the planner only for grasps within this angle of straight down (base frame), rad,
    /// per gripper (`PlanOptions.approach_limit`); `None`: no limit (the paper's protocol).
    /// Steep side grasps in clutter meet what the camera does not see.
    pub parallel_max_tilt: Option<f64>,
    pub vacuum_max_tilt: Option<f64>,
    /// Keep the parallel jaws (`CellLayout::parallel_jaws`) this far above the table top, m:
    /// a planned grasp whose jaws would pass lower is raised by the shortfall, up to
    /// `MAX_TABLE_RAISE_M` (a deeper one is executed as planned and the table stops it).
    /// Planners accept grasps that graze the table, and the arm's execution error (±2 mm,
    /// ±2°) then drives the fingertips into it. `None`: execute as planned.
    #[serde(default)]
    pub table_clearance: Option<f64>,
    /// Try the parts the cell has failed on least first: a part's failures are the grasps
    /// that failed in this trial within this distance (m) of any of the frame's grasps on
    /// the same planner instance, and only the candidates on the least-failed parts are
    /// offered to the ordering. What the camera cannot see (a porous or slippery part)
    /// makes one part fail again and again, and under the paper's rule three such misses
    /// in a row end the trial with pickable parts still on the table. `None`: the planner's
    /// ranking alone (the paper's protocol).
    #[serde(default)]
    pub defer_failed_parts: Option<f64>,
    /// The same deferral counting only the cup's misses that read a partial vacuum
    /// (`LEAK_VACUUM_KPA`): the cup sat on the part and air came through it, as through
    /// fabric or foam, which another spot of the same part will not change. A miss with no
    /// vacuum at all (the lip off the part, a new spot may hold) or a full one (sealed, too
    /// heavy at that spot) does not count. `None`: off.
    #[serde(default)]
    pub defer_leaking_parts: Option<f64>,
    /// Switch-aware ordering keeps the mounted tool until this many attempts in a row have
    /// failed, then follows the planner's top pick (1: after any miss).
    #[serde(default = "one")]
    pub switch_after_failures: u32,
    /// Write a picture of every plan into this directory (`capture-NNN.png`, `picture.rs`);
    /// the plans then carry their maps for the switching mask.
    #[serde(default)]
    pub pictures: Option<std::path::PathBuf>,
}

fn one() -> u32 {
    1
}

impl RunnerConfig {
    /// `tool_fallback` radius of `--tool-fallback`: the other tool's grasps within 4 cm of
    /// a miss are on the same part for the parts of these scenes (≤ 12 cm across), m.
    pub const FALLBACK_RADIUS_M: f64 = 0.04;
    /// `table_clearance` of `--table-clearance-mm` when given without a value: the arm's
    /// position error plus its 2° at the fingertips' half-span, m.
    pub const TABLE_CLEARANCE_M: f64 = 0.004;
    /// Largest raise of a planned grasp for the table clearance, m: beyond it the grasp is
    /// somewhere else than planned.
    pub const MAX_TABLE_RAISE_M: f64 = 0.01;
    /// `defer_failed_parts` of `--defer-failed-parts`: a failed grasp point within 2 cm
    /// (one cup diameter) of a part's grasps was on that part, m.
    pub const DEFER_RADIUS_M: f64 = 0.02;
    /// Vacuum a leaking part leaves at the cup, kPa below ambient: more than sensor noise,
    /// less than half the supply's 80 kPa (a sealed cup reads close to the supply).
    pub const LEAK_VACUUM_KPA: (f64, f64) = (2.0, 40.0);
}

impl Default for RunnerConfig {
    fn default() -> Self {
        RunnerConfig {
            max_consecutive_failures: 3,
            max_attempts: 40,
            max_grasps_per_gripper: 20,
            max_grasps_per_object: 0,
            grip_force: 40.0,
            open_margin: 0.01,
            max_opening: 0.1,
            avoid_failed: Some((0.02, 20f64.to_radians())),
            tool_fallback: None,
            parallel_max_tilt: None,
            vacuum_max_tilt: None,
            table_clearance: None,
            defer_failed_parts: None,
            defer_leaking_parts: None,
            switch_after_failures: 1,
            pictures: None,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The planner found nothing to pick (or only grasps that already failed).
    NothingToPick,
    ConsecutiveFailures,
    AttemptLimit,
    /// The link to the robot controller failed mid-trial (`TrialLog::interruption` says how).
    Interrupted,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AttemptOutcome {
    Picked,
    /// The grasp closed but the part was not held after the lift.
    Missed,
    /// The arm could not reach the grasp (no IK solution / protective stop); nothing closed.
    Unreachable,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct AttemptLog {
    pub tool: ToolId,
    pub score: f32,
    pub outcome: AttemptOutcome,
    /// The other tool tried after this object's failed pick (`RunnerConfig::tool_fallback`).
    #[serde(default)]
    pub fallback: bool,
}

/// What one clear-the-table trial did, from the cell's side.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct TrialLog {
    pub attempts: Vec<AttemptLog>,
    pub tool_changes: u32,
    pub captures: u32,
    /// Controller clock spent: motion, grippers, tool changes, captures.
    pub controller_time: Duration,
    /// Wall time waiting for the planner.
    pub planning_time: Duration,
    pub stop: Option<StopReason>,
    /// Why the trial was interrupted (`StopReason::Interrupted`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interruption: Option<String>,
}

/// Makes sure `tool` is mounted; returns whether a tool change happened.
pub async fn ensure_tool<R: RobotController>(robot: &mut R, layout: &CellLayout, tool: ToolId) -> Result<bool, CellError> {
    let state = robot.state().await?;
    if state.tool == Some(tool) {
        return Ok(false);
    }
    if let Some(current) = state.tool {
        let station = layout.station_for(current).ok_or(CellError::Layout(format!("no stand for the {} tool", current.name())))?;
        robot.detach_tool(station, &layout.tool_offsets).await?;
    }
    let station = layout.station_for(tool).ok_or(CellError::Layout(format!("no stand for the {} tool", tool.name())))?;
    robot.attach_tool(station, &layout.tool_offsets).await?;
    Ok(true)
}

async fn release<R: RobotController>(robot: &mut R, tool: ToolId, cfg: &RunnerConfig) -> RobotResult<()> {
    match tool {
        ToolId::Parallel => robot.set_gripper_width(cfg.max_opening).await.map(|_| ()),
        ToolId::Vacuum => robot.set_vacuum(false).await.map(|_| ()),
    }
}

/// The finger opening for a parallel pick.
fn opening(pick: &PickCandidate, cfg: &RunnerConfig) -> f64 {
    (pick.width + cfg.open_margin).min(cfg.max_opening)
}

/// `tcp` raised along base z so the jaws stay `clearance` above the table top, when that
/// takes at most `RunnerConfig::MAX_TABLE_RAISE_M`; otherwise unchanged.
pub fn clear_of_table(tcp: &Isometry3<f64>, jaws: &ParallelJaws, opening: f64, table_z: f64, clearance: f64) -> Isometry3<f64> {
    let shortfall = table_z + clearance - jaws.lowest_z(tcp, opening);
    if shortfall > 0.0 && shortfall <= RunnerConfig::MAX_TABLE_RAISE_M { Translation3::new(0.0, 0.0, shortfall) * tcp } else { *tcp }
}

/// Executes one pick: pre-grasp, straight in, close, lift, check the sensor, drop in the bin.
pub async fn execute_pick<R: RobotController>(
    robot: &mut R,
    layout: &CellLayout,
    cfg: &RunnerConfig,
    pick: &PickCandidate,
) -> Result<AttemptOutcome, CellError> {
    Ok(execute_pick_sensed(robot, layout, cfg, pick).await?.outcome)
}

/// What one pick did, with what the cup's vacuum sensor read when it closed on the part.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PickReport {
    pub outcome: AttemptOutcome,
    /// Gauge pressure at the cup right after the vacuum came on, kPa (vacuum picks that got
    /// that far).
    pub vacuum_kpa: Option<f64>,
}

/// `execute_pick`, also reporting the vacuum sensor.
pub async fn execute_pick_sensed<R: RobotController>(
    robot: &mut R,
    layout: &CellLayout,
    cfg: &RunnerConfig,
    pick: &PickCandidate,
) -> Result<PickReport, CellError> {
    let unsensed = |outcome| PickReport { outcome, vacuum_kpa: None };
    let current = robot.state().await?.tcp.rotation;
    let mut tcp = nearest_equivalent(pick, &current);
    if let (ToolId::Parallel, Some(clearance)) = (pick.tool, cfg.table_clearance) {
        tcp = clear_of_table(&tcp, &layout.parallel_jaws, opening(pick, cfg), layout.table_top_z(), clearance);
    }
    let approach = tcp.rotation * Vector3::x();
    let pre = Translation3::from(-approach * layout.pregrasp_distance) * tcp;
    if pick.tool == ToolId::Parallel {
        robot.set_gripper_width(opening(pick, cfg)).await?;
    }
    let reached = async {
        robot.move_joint(MoveTarget::Pose(pre)).await?;
        robot.move_linear(tcp).await
    }
    .await;
    match reached {
        Ok(_) => {}
        Err(RobotError::Unreachable { .. }) => return Ok(unsensed(AttemptOutcome::Unreachable)),
        Err(RobotError::NotReady { .. }) => {
            // A protective stop (e.g. the target below the table): clear it and back off.
            robot.reset_protective_stop().await?;
            robot.move_joint(MoveTarget::Joints(layout.home_joints)).await?;
            return Ok(unsensed(AttemptOutcome::Unreachable));
        }
        Err(e) => return Err(e.into()),
    }
    let mut vacuum_kpa = None;
    let carried = async {
        match pick.tool {
            ToolId::Parallel => robot.grip(cfg.grip_force).await.map(|_| ())?,
            ToolId::Vacuum => vacuum_kpa = Some(robot.set_vacuum(true).await?.pressure_kpa),
        }
        let lift = Translation3::from(Vector3::z() * layout.lift_height) * tcp;
        robot.move_linear(lift).await?;
        let held = match pick.tool {
            ToolId::Parallel => robot.gripper_status().await?.object_detected,
            ToolId::Vacuum => robot.vacuum_status().await?.part_present,
        };
        if held {
            robot.move_joint(MoveTarget::Pose(layout.bin_drop)).await?;
        }
        Ok::<bool, RobotError>(held)
    }
    .await;
    let held = match carried {
        Ok(held) => held,
        Err(RobotError::Unreachable { .. } | RobotError::NotReady { .. }) => {
            // The lift or the way to the bin is blocked: let go and start over from home.
            robot.reset_protective_stop().await?;
            release(robot, pick.tool, cfg).await?;
            robot.move_joint(MoveTarget::Joints(layout.home_joints)).await?;
            return Ok(PickReport { outcome: AttemptOutcome::Missed, vacuum_kpa });
        }
        Err(e) => return Err(e.into()),
    };
    release(robot, pick.tool, cfg).await?;
    let outcome = if held { AttemptOutcome::Picked } else { AttemptOutcome::Missed };
    Ok(PickReport { outcome, vacuum_kpa })
}

/// The cell a trial drives.
pub struct CellParts<'a, R, C, P> {
    pub robot: &'a mut R,
    pub camera: &'a mut C,
    pub planner: &'a mut P,
    pub layout: &'a CellLayout,
}

/// What a trial chooses: the gripper policy, the pick ordering and the runner's settings.
#[derive(Clone, Copy, Debug)]
pub struct Trial<'a> {
    pub policy: Policy,
    pub ordering: Ordering,
    pub config: &'a RunnerConfig,
}

/// The picks a trial has missed, for the avoidance, fallback and deferral rules.
#[derive(Default)]
struct Misses {
    failed: Vec<PickCandidate>,
    /// Misses with a partial vacuum at the cup (`RunnerConfig::defer_leaking_parts`).
    leaked: Vec<PickCandidate>,
    /// Misses since the last pick that held.
    consecutive: u32,
}

/// What the frame offers to pick: the other tool at the last miss, or the ranked candidates.
enum Choice {
    Fallback(PickCandidate),
    Ranked(Vec<PickCandidate>),
}

impl Misses {
    /// Misses each deferral must place on the frame's parts (`defer_*`): none, no deferring.
    fn to_place(&self, cfg: &RunnerConfig) -> Vec<(f64, &[PickCandidate])> {
        [(cfg.defer_failed_parts, self.failed.as_slice()), (cfg.defer_leaking_parts, self.leaked.as_slice())]
            .into_iter()
            .filter_map(|(radius, misses)| radius.filter(|_| !misses.is_empty()).map(|r| (r, misses)))
            .collect()
    }

    /// Whether `c` is far from every failed pick of its tool (`RunnerConfig::avoid_failed`).
    fn untried(&self, c: &PickCandidate, cfg: &RunnerConfig) -> bool {
        match cfg.avoid_failed {
            None => true,
            Some((radius, angle)) => !self
                .failed
                .iter()
                .any(|f| f.tool == c.tool && (f.point - c.point).norm() < radius && f.approach().angle(&c.approach()) < angle),
        }
    }

    /// The frame's choice: after a miss (and not right after a fallback), the other tool's
    /// best grasp near it when the policy switches tools; else the untried candidates, parts
    /// with fewer misses first.
    fn choose(
        &self,
        plan: &multigrasp_api::v1::FramePlan,
        planned: Vec<PickCandidate>,
        camera_to_base: &Isometry3<f64>,
        to_place: &[(f64, &[PickCandidate])],
        after_fallback: bool,
        trial: Trial<'_>,
    ) -> Result<Choice, CellError> {
        let cfg = trial.config;
        let untried = |c: &PickCandidate| self.untried(c, cfg);
        if let (Some(radius), Some(miss)) = (cfg.tool_fallback, self.failed.last())
            && self.consecutive > 0
            && trial.policy.switches()
            && !after_fallback
            && let Some(f) = other_tool_pick(plan, miss, radius, camera_to_base, &untried)?
        {
            return Ok(Choice::Fallback(f));
        }
        let mut ranked: Vec<PickCandidate> = planned.into_iter().filter(|c| untried(c)).collect();
        if !to_place.is_empty() {
            let parts = PartIndex::from_plan(plan, camera_to_base)?;
            for (radius, misses) in to_place {
                ranked = least_failed_parts(ranked, &parts, misses, *radius);
            }
        }
        Ok(Choice::Ranked(ranked))
    }

    /// Counts a pick's outcome.
    fn record(&mut self, pick: &PickCandidate, outcome: AttemptOutcome, vacuum_kpa: Option<f64>) {
        if outcome == AttemptOutcome::Picked {
            self.consecutive = 0;
            return;
        }
        self.failed.push(pick.clone());
        if leaks(vacuum_kpa) {
            self.leaked.push(pick.clone());
        }
        self.consecutive += 1;
    }
}

/// The approach limit of `RunnerConfig::{parallel,vacuum}_max_tilt` in the camera frame:
/// the tilt is measured from straight down in the base frame.
fn approach_limit(camera_to_base: &Isometry3<f64>, cfg: &RunnerConfig) -> Option<multigrasp_api::v1::ApproachLimit> {
    if cfg.parallel_max_tilt.is_none() && cfg.vacuum_max_tilt.is_none() {
        return None;
    }
    let down = camera_to_base.inverse_transform_vector(&-Vector3::z());
    Some(multigrasp_api::v1::ApproachLimit {
        reference: Some(multigrasp_api::v1::Vec3 { x: down.x as f32, y: down.y as f32, z: down.z as f32 }),
        parallel_max_angle: cfg.parallel_max_tilt.unwrap_or(0.0) as f32,
        vacuum_max_angle: cfg.vacuum_max_tilt.unwrap_or(0.0) as f32,
    })
}

/// The planner's ranked picks of a plan in the base frame (its recommended pick when the plan
/// has no switching decision).
fn planned_picks(plan: &multigrasp_api::v1::FramePlan, camera_to_base: &Isometry3<f64>) -> Result<Vec<PickCandidate>, CellError> {
    match &plan.switching {
        Some(s) if !s.ranked_picks.is_empty() => s.ranked_picks.iter().map(|g| from_grasp(g, camera_to_base)).collect(),
        _ => plan.recommended_pick.iter().map(|g| from_grasp(g, camera_to_base)).collect(),
    }
}

/// Asks the planner about one capture (timed into the log) and draws the plan when
/// `RunnerConfig::pictures` asks for it.
async fn plan_capture<P: PlanSource>(
    planner: &mut P,
    points: &[[f32; 3]],
    options: &multigrasp_api::v1::PlanOptions,
    log: &mut TrialLog,
    cfg: &RunnerConfig,
) -> Result<multigrasp_api::v1::FramePlan, CellError> {
    let asked = Instant::now();
    let plan = planner.plan(&format!("capture-{}", log.captures), log.captures as u64, points, options.clone()).await?;
    log.planning_time += asked.elapsed();
    if let Some(dir) = &cfg.pictures {
        let path = dir.join(format!("capture-{:03}.png", log.captures));
        // A picture is for people: failing to write one does not stop the cell.
        if let Err(e) = super::picture::write_plan_picture(&path, points, &plan, GripperGeometry::default()) {
            tracing::warn!(error = %e, "no picture of the plan");
        }
    }
    Ok(plan)
}

/// Runs the protocol once: capture, plan, pick, until the table is clear or a limit stops
/// it. `on_plan` sees every frame's candidates (the harness uses it to count detected
/// objects).
pub async fn clear_table<R, C, P, F>(cell: CellParts<'_, R, C, P>, trial: Trial<'_>, mut on_plan: F) -> Result<TrialLog, CellError>
where
    R: RobotController,
    C: DepthCamera,
    P: PlanSource,
    F: FnMut(&[PickCandidate]) + Send,
{
    let CellParts { robot, camera, planner, layout } = cell;
    let cfg = trial.config;
    let start = robot.state().await?.controller_time;
    let mut log = TrialLog::default();
    let mut misses = Misses::default();
    let mut options = trial.policy.plan_options(cfg.max_grasps_per_gripper);
    options.max_grasps_per_object = cfg.max_grasps_per_object;
    // The trial's loop; a failure of the controller link ends it as interrupted (below).
    let run = async {
        let stop = loop {
            if log.attempts.len() as u32 >= cfg.max_attempts {
                break StopReason::AttemptLimit;
            }
            let frame = camera.capture().await?;
            log.captures += 1;
            let points = crop_to_workspace(&frame.points, &frame.camera_to_base, &layout.workspace);
            if let Some(limit) = approach_limit(&frame.camera_to_base, cfg) {
                options.approach_limit = Some(limit);
            }
            // The deferrals tell parts apart by the planner's per-point instance labels.
            let to_place = misses.to_place(cfg);
            options.return_maps = !to_place.is_empty() || cfg.pictures.is_some();
            let plan = plan_capture(planner, &points, &options, &mut log, cfg).await?;
            let planned = planned_picks(&plan, &frame.camera_to_base)?;
            on_plan(&planned);
            let after_fallback = log.attempts.last().is_some_and(|a| a.fallback);
            let (pick, is_fallback) = match misses.choose(&plan, planned, &frame.camera_to_base, &to_place, after_fallback, trial)? {
                Choice::Fallback(f) => (f, true),
                Choice::Ranked(ranked) if ranked.is_empty() => break StopReason::NothingToPick,
                Choice::Ranked(mut ranked) => {
                    let mounted = robot.state().await?.tool;
                    let i = trial.ordering.choose(&ranked, mounted, misses.consecutive, cfg.switch_after_failures);
                    (ranked.swap_remove(i), false)
                }
            };
            if ensure_tool(robot, layout, pick.tool).await? {
                log.tool_changes += 1;
            }
            let PickReport { outcome, vacuum_kpa } = execute_pick_sensed(robot, layout, cfg, &pick).await?;
            tracing::debug!(tool = pick.tool.name(), score = pick.score, ?outcome, "pick attempt");
            log.attempts.push(AttemptLog { tool: pick.tool, score: pick.score, outcome, fallback: is_fallback });
            misses.record(&pick, outcome, vacuum_kpa);
            if outcome != AttemptOutcome::Picked && misses.consecutive >= cfg.max_consecutive_failures {
                break StopReason::ConsecutiveFailures;
            }
        };
        let end = robot.state().await?.controller_time;
        Ok::<_, CellError>((stop, end))
    };
    match run.await {
        Ok((stop, end)) => {
            log.stop = Some(stop);
            log.controller_time = end.saturating_sub(start);
            Ok(log)
        }
        // The controller is out of reach: the cell sends nothing more (a real controller's
        // own watchdog stops the arm) and the trial reports what it did up to the fault.
        Err(CellError::Robot(e @ (RobotError::Comms { .. } | RobotError::Timeout { .. }))) => {
            tracing::warn!(error = %e, attempts = log.attempts.len(), "the controller link failed; the trial stops");
            log.stop = Some(StopReason::Interrupted);
            log.interruption = Some(e.to_string());
            Ok(log)
        }
        Err(e) => Err(e),
    }
}

/// Whether a missed cup pick's sensor reading says the part leaks (`RunnerConfig::
/// LEAK_VACUUM_KPA`); `None` (no vacuum pick) never does.
pub fn leaks(vacuum_kpa: Option<f64>) -> bool {
    let (low, high) = RunnerConfig::LEAK_VACUUM_KPA;
    vacuum_kpa.is_some_and(|p| (low..high).contains(&-p))
}

/// Which of the frame's planner instances a base-frame point lies on.
#[derive(Clone, Debug)]
pub enum PartIndex {
    /// The frame's per-point instance labels (`GraspMaps`, asked for with `return_maps`),
    /// base frame: a point is on the instance of the nearest labelled point.
    Labels { points: Vec<Point3<f64>>, instance: Vec<i32> },
    /// A planner that sent no maps: each instance's grasp points (both grippers). Sparse
    /// on a large part, so a miss between its grasps may go unassigned.
    GraspPoints(BTreeMap<i32, Vec<Point3<f64>>>),
}

impl PartIndex {
    /// From the plan's maps when it has them, else from its grasps.
    pub fn from_plan(plan: &multigrasp_api::v1::FramePlan, camera_to_base: &Isometry3<f64>) -> Result<Self, CellError> {
        if let Some(m) = &plan.maps {
            let bad = |reason: String| CellError::BadGrasp { field: "maps", reason };
            let n = m.num_points as usize;
            if m.points_xyz_le_f32.len() != n * 12 || m.instance_le_i32.len() != n * 4 {
                return Err(bad(format!(
                    "{n} points need {} point bytes and {} instance bytes, got {} and {}",
                    n * 12,
                    n * 4,
                    m.points_xyz_le_f32.len(),
                    m.instance_le_i32.len()
                )));
            }
            let points = crate::planner::unpack_xyz(&m.points_xyz_le_f32)
                .unwrap_or_default()
                .into_iter()
                .map(|[x, y, z]| camera_to_base * Point3::new(x as f64, y as f64, z as f64))
                .collect();
            let instance = m.instance_le_i32.chunks_exact(4).map(|b| i32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
            return Ok(PartIndex::Labels { points, instance });
        }
        let mut by_object: BTreeMap<i32, Vec<Point3<f64>>> = BTreeMap::new();
        for g in plan.parallel_grasps.iter().chain(&plan.vacuum_grasps) {
            let c = from_grasp(g, camera_to_base)?;
            by_object.entry(c.object_id).or_default().push(c.point);
        }
        Ok(PartIndex::GraspPoints(by_object))
    }

    /// The instance of the labelled point (or grasp point) nearest to `p` within `radius`;
    /// `None` for background or nothing that close.
    pub fn instance_at(&self, p: &Point3<f64>, radius: f64) -> Option<i32> {
        let nearest = |pairs: &mut dyn Iterator<Item = (i32, &Point3<f64>)>| {
            pairs.map(|(id, q)| (id, (q - p).norm())).filter(|&(_, d)| d < radius).min_by(|a, b| a.1.total_cmp(&b.1)).map(|(id, _)| id)
        };
        let id = match self {
            PartIndex::Labels { points, instance } => nearest(&mut instance.iter().copied().zip(points)),
            PartIndex::GraspPoints(by_object) => nearest(&mut by_object.iter().flat_map(|(id, pts)| pts.iter().map(move |q| (*id, q)))),
        };
        id.filter(|&id| id >= 0)
    }
}

/// The candidates on the parts with the fewest failures so far (`RunnerConfig::
/// defer_failed_parts`), in their ranked order. A part is the candidate's planner instance
/// (a failure counts on it when the failed grasp point lies on it, `PartIndex`); a
/// failure within `radius` of the candidate's own point counts too, and is all that
/// counts for a candidate without an instance.
pub fn least_failed_parts(ranked: Vec<PickCandidate>, parts: &PartIndex, failed: &[PickCandidate], radius: f64) -> Vec<PickCandidate> {
    let failed_on: Vec<Option<i32>> = failed.iter().map(|f| parts.instance_at(&f.point, radius)).collect();
    let failures_on = |c: &PickCandidate| -> usize {
        failed
            .iter()
            .zip(&failed_on)
            .filter(|(f, on)| (c.object_id >= 0 && **on == Some(c.object_id)) || (f.point - c.point).norm() < radius)
            .count()
    };
    let counts: Vec<usize> = ranked.iter().map(failures_on).collect();
    let Some(&least) = counts.iter().min() else { return ranked };
    ranked.into_iter().zip(counts).filter(|&(_, n)| n == least).map(|(c, _)| c).collect()
}

/// The best grasp of the tool other than `miss.tool` within `radius` of the failed grasp
/// point, from all of the frame's grasps (the switching policy's pick list holds only the
/// tool it chose per object).
fn other_tool_pick(
    plan: &multigrasp_api::v1::FramePlan,
    miss: &PickCandidate,
    radius: f64,
    camera_to_base: &nalgebra::Isometry3<f64>,
    untried: &dyn Fn(&PickCandidate) -> bool,
) -> Result<Option<PickCandidate>, CellError> {
    let grasps = match miss.tool {
        ToolId::Parallel => &plan.vacuum_grasps,
        ToolId::Vacuum => &plan.parallel_grasps,
    };
    let mut best: Option<PickCandidate> = None;
    for g in grasps {
        let c = from_grasp(g, camera_to_base)?;
        if (c.point - miss.point).norm() < radius && untried(&c) && best.as_ref().is_none_or(|b| c.score > b.score) {
            best = Some(c);
        }
    }
    Ok(best)
}

#[cfg(test)]
mod tests {
    use super::*;
    use multigrasp_api::v1 as pb;

    fn cand(object_id: i32, x: f64, score: f32) -> PickCandidate {
        let point = Point3::new(x, 0.0, 0.0);
        PickCandidate { tool: ToolId::Vacuum, score, tcp: Isometry3::translation(x, 0.0, 0.0), width: 0.0, object_id, point }
    }

    #[test]
    fn parts_failed_on_least_come_first_and_a_part_is_its_planner_instance() {
        // Part 0 spans x ∈ [0, 0.08]: its best grasp (x = 0.08) is 8 cm from the earlier miss
        // at x = 0, but another of its grasps lies on the miss.
        let ranked = vec![cand(0, 0.08, 0.9), cand(1, 0.3, 0.8), cand(-1, 0.6, 0.7), cand(2, 0.9, 0.6)];
        let parts = PartIndex::GraspPoints(BTreeMap::from([
            (0, vec![Point3::new(0.0, 0.0, 0.0), Point3::new(0.08, 0.0, 0.0)]),
            (1, vec![Point3::new(0.3, 0.0, 0.0)]),
            (2, vec![Point3::new(0.9, 0.0, 0.0)]),
        ]));
        let r = RunnerConfig::DEFER_RADIUS_M;
        let ids = |v: Vec<PickCandidate>| v.iter().map(|c| c.object_id).collect::<Vec<_>>();
        assert_eq!(ids(least_failed_parts(ranked.clone(), &parts, &[], r)), vec![0, 1, -1, 2]);
        let miss_on_0 = cand(0, 0.005, 0.9);
        assert_eq!(ids(least_failed_parts(ranked.clone(), &parts, std::slice::from_ref(&miss_on_0), r)), vec![1, -1, 2]);
        // A candidate without an instance is judged by its own point.
        let miss_on_free = cand(-1, 0.61, 0.7);
        assert_eq!(ids(least_failed_parts(ranked.clone(), &parts, &[miss_on_0.clone(), miss_on_free.clone()], r)), vec![1, 2]);
        // Every part failed once: all come back, in the planner's order; twice on part 1: it waits.
        let all = [miss_on_0.clone(), miss_on_free, cand(1, 0.3, 0.8), cand(2, 0.9, 0.6), cand(1, 0.31, 0.8)];
        assert_eq!(ids(least_failed_parts(ranked.clone(), &parts, &all[..4], r)), vec![0, 1, -1, 2]);
        assert_eq!(ids(least_failed_parts(ranked, &parts, &all, r)), vec![0, -1, 2]);
        assert!(least_failed_parts(Vec::new(), &parts, &all, r).is_empty());
    }

    #[test]
    fn the_planners_point_labels_assign_a_miss_between_a_large_parts_grasps() {
        // Camera frame = base frame. Part 0 is labelled along x ∈ [0, 0.2] (its only grasp at
        // x = 0.2), part 1 along x ∈ [0.3, 0.32], background at x = 0.5.
        let mut xs: Vec<(f32, i32)> = (0..=20).map(|i| (i as f32 * 0.01, 0)).collect();
        xs.extend([(0.3, 1), (0.32, 1), (0.5, -1)]);
        let maps = pb::GraspMaps {
            num_points: xs.len() as u32,
            points_xyz_le_f32: xs.iter().flat_map(|(x, _)| [*x, 0.0, 0.0]).flat_map(f32::to_le_bytes).collect(),
            instance_le_i32: xs.iter().flat_map(|(_, id)| id.to_le_bytes()).collect(),
            ..Default::default()
        };
        let plan = pb::FramePlan { maps: Some(maps), ..Default::default() };
        let parts = PartIndex::from_plan(&plan, &Isometry3::identity()).unwrap();
        let r = RunnerConfig::DEFER_RADIUS_M;
        assert_eq!(parts.instance_at(&Point3::new(0.104, 0.0, 0.0), r), Some(0));
        assert_eq!(parts.instance_at(&Point3::new(0.31, 0.0, 0.0), r), Some(1));
        assert_eq!(parts.instance_at(&Point3::new(0.5, 0.0, 0.0), r), None);
        assert_eq!(parts.instance_at(&Point3::new(0.8, 0.0, 0.0), r), None);
        // A miss 10 cm from part 0's grasp defers part 0; by its grasp points alone it would not.
        let ranked = vec![cand(0, 0.2, 0.9), cand(1, 0.31, 0.5)];
        let miss = [cand(0, 0.1, 0.9)];
        let ids = |v: Vec<PickCandidate>| v.iter().map(|c| c.object_id).collect::<Vec<_>>();
        assert_eq!(ids(least_failed_parts(ranked.clone(), &parts, &miss, r)), vec![1]);
        let sparse =
            PartIndex::GraspPoints(BTreeMap::from([(0, vec![Point3::new(0.2, 0.0, 0.0)]), (1, vec![Point3::new(0.31, 0.0, 0.0)])]));
        assert_eq!(ids(least_failed_parts(ranked, &sparse, &miss, r)), vec![0, 1]);
        // Maps whose byte counts disagree with num_points are refused, naming the field.
        let short = pb::FramePlan { maps: Some(pb::GraspMaps { num_points: 2, ..Default::default() }), ..Default::default() };
        assert!(matches!(PartIndex::from_plan(&short, &Isometry3::identity()), Err(CellError::BadGrasp { field: "maps", .. })));
    }

    #[test]
    fn only_a_partial_vacuum_reads_as_a_leaking_part() {
        // The simulated cup reads supply × seal: fabric (porosity 0.85) ≈ −12 kPa, a lip off
        // the part 0, a sealed cup on a part too heavy for it ≈ −78 kPa.
        assert!(leaks(Some(-12.0)));
        assert!(!leaks(Some(0.0)));
        assert!(!leaks(Some(-1.0)));
        assert!(!leaks(Some(-78.0)));
        assert!(!leaks(None));
    }
}
