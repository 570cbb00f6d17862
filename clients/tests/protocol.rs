//! The clear-the-table protocol's stopping rule, against a scripted controller, camera and
//! planner (fakes: the rule is the runner's, not the world's).
use std::collections::VecDeque;
use std::time::Duration;

use multigrasp_api::v1 as pb;
use multigrasp_clients::cell::{
    AttemptOutcome, CellLayout, CellParts, Ordering, PlanSource, Policy, RunnerConfig, StopReason, Trial, TrialLog, clear_table,
};
use multigrasp_clients::planner::ClientError;
use multigrasp_clients::robot::*;
use nalgebra::Isometry3;

/// A controller that executes everything and reports a held part per the script.
struct ScriptedArm {
    held: VecDeque<bool>,
    holding: bool,
    tool: Option<ToolId>,
    clock: Duration,
}

impl ScriptedArm {
    fn new(script: &[bool]) -> Self {
        ScriptedArm { held: script.iter().copied().collect(), holding: false, tool: Some(ToolId::Parallel), clock: Duration::ZERO }
    }
    fn tick(&mut self) -> RobotState {
        self.clock += Duration::from_millis(500);
        self.snapshot()
    }
    fn snapshot(&self) -> RobotState {
        RobotState {
            joints: [0.0; 6],
            tcp: Isometry3::identity(),
            tool: self.tool,
            safety: SafetyState::Normal,
            tool_changer: ToolChangerStatus {
                locked: true,
                tool_present: self.tool.is_some(),
                in_stand: false,
                tool_id: self.tool,
                station: None,
            },
            controller_time: self.clock,
        }
    }
    fn close(&mut self) {
        self.holding = self.held.pop_front().unwrap_or(false);
    }
}

impl RobotController for ScriptedArm {
    async fn state(&mut self) -> RobotResult<RobotState> {
        Ok(self.snapshot())
    }
    async fn move_joint(&mut self, _: MoveTarget) -> RobotResult<RobotState> {
        Ok(self.tick())
    }
    async fn move_linear(&mut self, _: Isometry3<f64>) -> RobotResult<RobotState> {
        Ok(self.tick())
    }
    async fn move_path(&mut self, _: Vec<PathSegment>) -> RobotResult<RobotState> {
        Ok(self.tick())
    }
    async fn stop(&mut self) -> RobotResult<RobotState> {
        Ok(self.snapshot())
    }
    async fn reset_protective_stop(&mut self) -> RobotResult<RobotState> {
        Ok(self.snapshot())
    }
    async fn set_gripper_width(&mut self, width: f64) -> RobotResult<GripperStatus> {
        self.holding = false;
        Ok(GripperStatus { width, force: 0.0, object_detected: false })
    }
    async fn grip(&mut self, force: f64) -> RobotResult<GripperStatus> {
        self.close();
        Ok(GripperStatus { width: 0.05, force, object_detected: self.holding })
    }
    async fn gripper_status(&mut self) -> RobotResult<GripperStatus> {
        Ok(GripperStatus { width: 0.05, force: 0.0, object_detected: self.holding })
    }
    async fn set_vacuum(&mut self, on: bool) -> RobotResult<VacuumStatus> {
        if on {
            self.close()
        } else {
            self.holding = false
        }
        Ok(VacuumStatus { on, pressure_kpa: 0.0, part_present: self.holding })
    }
    async fn vacuum_status(&mut self) -> RobotResult<VacuumStatus> {
        Ok(VacuumStatus { on: true, pressure_kpa: -60.0, part_present: self.holding })
    }
    async fn tool_changer(&mut self) -> RobotResult<ToolChangerStatus> {
        Ok(self.snapshot().tool_changer)
    }
    async fn lock_tool(&mut self) -> RobotResult<ToolChangerStatus> {
        Ok(self.snapshot().tool_changer)
    }
    async fn unlock_tool(&mut self) -> RobotResult<ToolChangerStatus> {
        Ok(self.snapshot().tool_changer)
    }
    async fn attach_tool(&mut self, station: &ToolStation, _: &ToolOffsets) -> RobotResult<ToolChangerStatus> {
        self.tool = Some(station.tool);
        Ok(self.tick().tool_changer)
    }
    async fn detach_tool(&mut self, _: &ToolStation, _: &ToolOffsets) -> RobotResult<ToolChangerStatus> {
        self.tool = None;
        Ok(self.tick().tool_changer)
    }
}

struct StillCamera;
impl DepthCamera for StillCamera {
    async fn capture(&mut self) -> RobotResult<CameraFrame> {
        Ok(CameraFrame { points: vec![[0.0, 0.0, 0.6]; 8], camera_to_base: Isometry3::identity(), controller_time: Duration::ZERO })
    }
}

/// Answers `frames_with_picks` frames with one parallel pick each, then nothing.
struct CountingPlanner {
    frames_with_picks: usize,
    calls: usize,
}

impl PlanSource for CountingPlanner {
    async fn plan(&mut self, frame_id: &str, sequence: u64, _: &[[f32; 3]], _: pb::PlanOptions) -> Result<pb::FramePlan, ClientError> {
        self.calls += 1;
        let pick = pb::Grasp {
            gripper: pb::GripperType::Parallel as i32,
            score: 0.8,
            position: Some(pb::Vec3 { x: 0.5, y: 0.0, z: 0.05 }),
            rotation: Some(pb::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
            params: Some(pb::grasp::Params::Parallel(pb::ParallelGraspParams { width: 0.04, depth: 0.02, angle: 0.0, height: 0.02 })),
            ..Default::default()
        };
        let picks = if self.calls <= self.frames_with_picks { vec![pick] } else { Vec::new() };
        Ok(pb::FramePlan {
            frame_id: frame_id.into(),
            sequence,
            switching: Some(pb::SwitchingResult {
                ranked_picks: picks.clone(),
                recommended_pick: picks.first().cloned(),
                ..Default::default()
            }),
            recommended_pick: picks.first().cloned(),
            ..Default::default()
        })
    }
    async fn model_info(&mut self) -> Result<pb::ModelInfo, ClientError> {
        Ok(pb::ModelInfo::default())
    }
}

/// One trial on the still camera and the default layout, in greedy order.
async fn run<P: PlanSource>(arm: &mut ScriptedArm, planner: &mut P, policy: Policy, cfg: &RunnerConfig) -> TrialLog {
    let layout = CellLayout::default();
    let cell = CellParts { robot: arm, camera: &mut StillCamera, planner, layout: &layout };
    clear_table(cell, Trial { policy, ordering: Ordering::Greedy, config: cfg }, |_| {}).await.unwrap()
}

async fn trial(script: &[bool], frames_with_picks: usize) -> TrialLog {
    let mut arm = ScriptedArm::new(script);
    let mut planner = CountingPlanner { frames_with_picks, calls: 0 };
    // The paper's rule literally: the same grasp may be tried again.
    let cfg = RunnerConfig { avoid_failed: None, ..RunnerConfig::default() };
    run(&mut arm, &mut planner, Policy::ParallelOnly, &cfg).await
}

#[tokio::test]
async fn three_consecutive_failures_stop_the_trial() {
    let log = trial(&[false, false, false, true], 100).await;
    assert_eq!(log.stop, Some(StopReason::ConsecutiveFailures));
    assert_eq!(log.attempts.len(), 3);
    // A success resets the count: F F S F F F → six attempts.
    let log = trial(&[false, false, true, false, false, false, true], 100).await;
    assert_eq!(log.stop, Some(StopReason::ConsecutiveFailures));
    let outcomes: Vec<_> = log.attempts.iter().map(|a| a.outcome).collect();
    assert_eq!(outcomes.len(), 6);
    assert_eq!(outcomes[2], AttemptOutcome::Picked);
    assert!(log.controller_time > Duration::ZERO);
}

#[tokio::test]
async fn a_picture_is_written_for_every_plan() {
    let dir = std::env::temp_dir().join(format!("mg-cell-pictures-{}", std::process::id()));
    let mut arm = ScriptedArm::new(&[true, true]);
    let mut planner = CountingPlanner { frames_with_picks: 2, calls: 0 };
    let cfg = RunnerConfig { avoid_failed: None, pictures: Some(dir.clone()), ..RunnerConfig::default() };
    let log = run(&mut arm, &mut planner, Policy::ParallelOnly, &cfg).await;
    for capture in 1..=log.captures {
        let png = std::fs::read(dir.join(format!("capture-{capture:03}.png"))).unwrap_or_else(|e| panic!("capture {capture}: {e}"));
        assert_eq!(&png[1..4], b"PNG");
    }
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), log.captures as usize);
    std::fs::remove_dir_all(&dir).ok();
}

#[tokio::test]
async fn nothing_to_pick_ends_the_trial() {
    let log = trial(&[true, true], 2).await;
    assert_eq!(log.stop, Some(StopReason::NothingToPick));
    assert_eq!(log.attempts.len(), 2);
    assert_eq!(log.captures, 3);
    assert_eq!(log.tool_changes, 0);
    let log = trial(&[], 0).await;
    assert_eq!((log.attempts.len(), log.stop), (0, Some(StopReason::NothingToPick)));
}

#[tokio::test]
async fn the_attempt_limit_bounds_a_planner_that_never_runs_dry() {
    let script: Vec<bool> = std::iter::repeat_n([true, false], 40).flatten().collect();
    let mut arm = ScriptedArm::new(&script);
    let mut planner = CountingPlanner { frames_with_picks: usize::MAX, calls: 0 };
    let cfg = RunnerConfig { max_attempts: 7, avoid_failed: None, ..RunnerConfig::default() };
    let log = run(&mut arm, &mut planner, Policy::ParallelOnly, &cfg).await;
    assert_eq!((log.attempts.len(), log.stop), (7, Some(StopReason::AttemptLimit)));
}

#[tokio::test]
async fn a_grasp_that_failed_is_not_tried_again() {
    let mut arm = ScriptedArm::new(&[false, true]);
    let mut planner = CountingPlanner { frames_with_picks: usize::MAX, calls: 0 };
    let log = run(&mut arm, &mut planner, Policy::ParallelOnly, &RunnerConfig::default()).await;
    // The planner proposes only the grasp that just failed: nothing is left to pick.
    assert_eq!((log.attempts.len(), log.stop), (1, Some(StopReason::NothingToPick)));
}

fn grasp(gripper: pb::GripperType, score: f32, x: f32) -> pb::Grasp {
    let params = match gripper {
        pb::GripperType::Vacuum => pb::grasp::Params::Vacuum(pb::VacuumGraspParams::default()),
        _ => pb::grasp::Params::Parallel(pb::ParallelGraspParams { width: 0.04, depth: 0.02, angle: 0.0, height: 0.02 }),
    };
    pb::Grasp {
        gripper: gripper as i32,
        score,
        position: Some(pb::Vec3 { x, y: 0.0, z: 0.05 }),
        rotation: Some(pb::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
        params: Some(params),
        ..Default::default()
    }
}

/// Under a switching policy the pick list holds one parallel grasp; all grasps hold a
/// vacuum grasp on the same part (1 cm away) and a better one on another part (30 cm away).
struct TwoToolPlanner;

impl PlanSource for TwoToolPlanner {
    async fn plan(&mut self, frame_id: &str, sequence: u64, _: &[[f32; 3]], _: pb::PlanOptions) -> Result<pb::FramePlan, ClientError> {
        let pick = grasp(pb::GripperType::Parallel, 0.8, 0.5);
        Ok(pb::FramePlan {
            frame_id: frame_id.into(),
            sequence,
            parallel_grasps: vec![pick],
            vacuum_grasps: vec![grasp(pb::GripperType::Vacuum, 0.9, 0.8), grasp(pb::GripperType::Vacuum, 0.3, 0.51)],
            switching: Some(pb::SwitchingResult { ranked_picks: vec![pick], recommended_pick: Some(pick), ..Default::default() }),
            recommended_pick: Some(pick),
            ..Default::default()
        })
    }
    async fn model_info(&mut self) -> Result<pb::ModelInfo, ClientError> {
        Ok(pb::ModelInfo::default())
    }
}

#[tokio::test]
async fn tool_fallback_tries_the_other_tool_on_the_part_that_was_missed() {
    let cfg = RunnerConfig { tool_fallback: Some(RunnerConfig::FALLBACK_RADIUS_M), ..RunnerConfig::default() };
    let run = |cfg: RunnerConfig, policy: Policy| async move {
        let mut arm = ScriptedArm::new(&[false, false, false]);
        run(&mut arm, &mut TwoToolPlanner, policy, &cfg).await
    };
    // The parallel pick misses; the vacuum grasp on the same part goes next (not the better
    // one elsewhere); after the fallback misses too, nothing untried is left in the list.
    let log = run(cfg.clone(), Policy::Zscore).await;
    let tried: Vec<(ToolId, bool)> = log.attempts.iter().map(|a| (a.tool, a.fallback)).collect();
    assert_eq!(tried, vec![(ToolId::Parallel, false), (ToolId::Vacuum, true)]);
    assert_eq!(log.attempts[1].score, 0.3);
    assert_eq!((log.tool_changes, log.stop), (1, Some(StopReason::NothingToPick)));
    // Off (the paper's protocol), or a single-tool policy: no fallback.
    let log = run(RunnerConfig::default(), Policy::Zscore).await;
    assert_eq!((log.attempts.len(), log.stop), (1, Some(StopReason::NothingToPick)));
    let log = run(cfg, Policy::ParallelOnly).await;
    assert_eq!(log.attempts.len(), 1);
}

/// Records the options of every request, answers nothing to pick.
struct RecordingPlanner(Vec<pb::PlanOptions>);

impl PlanSource for RecordingPlanner {
    async fn plan(
        &mut self,
        frame_id: &str,
        sequence: u64,
        _: &[[f32; 3]],
        options: pb::PlanOptions,
    ) -> Result<pb::FramePlan, ClientError> {
        self.0.push(options);
        Ok(pb::FramePlan { frame_id: frame_id.into(), sequence, ..Default::default() })
    }
    async fn model_info(&mut self) -> Result<pb::ModelInfo, ClientError> {
        Ok(pb::ModelInfo::default())
    }
}

#[tokio::test]
async fn tilt_limits_ask_for_grasps_from_above_in_the_camera_frame() {
    let cfg = RunnerConfig { parallel_max_tilt: Some(0.5), ..RunnerConfig::default() };
    let mut planner = RecordingPlanner(Vec::new());
    let mut arm = ScriptedArm::new(&[]);
    run(&mut arm, &mut planner, Policy::Zscore, &cfg).await;
    // The still camera's frame is the base frame: straight down is −z.
    let limit = planner.0[0].approach_limit.unwrap();
    let r = limit.reference.unwrap();
    assert_eq!((r.x, r.y, r.z), (0.0, 0.0, -1.0));
    assert_eq!((limit.parallel_max_angle, limit.vacuum_max_angle), (0.5, 0.0));
    // Off by default.
    let mut planner = RecordingPlanner(Vec::new());
    run(&mut arm, &mut planner, Policy::Zscore, &RunnerConfig::default()).await;
    assert!(planner.0[0].approach_limit.is_none());
}
