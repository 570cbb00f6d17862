//! The robot controller's link cut mid-pick, at every point of a tool change and a pick: the
//! cell gets a typed communication error at once and sends nothing more, the controller has
//! executed exactly the commands it answered (or the one whose answer was lost), the tool
//! changer never holds a tool unlocked outside its stand, and a clear-the-table trial reports
//! the interruption with what it did up to it.

mod common;

use std::future::Future;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering as AtomicOrdering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::box_with_top_pick;
use multigrasp_api::v1 as pb;
use multigrasp_clients::arm_server::{RemoteArm, serve};
use multigrasp_clients::cell::{
    AttemptOutcome, CellError, CellLayout, CellParts, Ordering, PickCandidate, PlanSource, Policy, RunnerConfig, StopReason, Trial,
    clear_table, ensure_tool, execute_pick,
};
use multigrasp_clients::planner::ClientError;
use multigrasp_clients::robot::*;
use multigrasp_clients::sim_arm::{SimArmConfig, SimCell};
use multigrasp_sim::scene::Scene;
use nalgebra::Isometry3;
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream};
use tokio::task::AbortHandle;

/// Per-command deadline of the cell's controller client.
const DEADLINE: Duration = Duration::from_secs(3);

/// A TCP link to the controller that can be cut: every connection through it is dropped
/// and no new one is accepted, as when the controller's process dies.
#[derive(Clone, Default)]
struct Link {
    tasks: Arc<Mutex<Vec<AbortHandle>>>,
}

impl Link {
    async fn open(upstream: SocketAddr) -> (Link, SocketAddr) {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let link = Link::default();
        let tasks = link.tasks.clone();
        let accept = tokio::spawn(async move {
            while let Ok((mut inbound, _)) = listener.accept().await {
                let Ok(mut outbound) = TcpStream::connect(upstream).await else { return };
                let pipe = tokio::spawn(async move {
                    let _ = tokio::io::copy_bidirectional(&mut inbound, &mut outbound).await;
                    let _ = inbound.shutdown().await;
                });
                tasks.lock().unwrap().push(pipe.abort_handle());
            }
        });
        link.tasks.lock().unwrap().push(accept.abort_handle());
        (link, addr)
    }

    fn cut(&self) {
        for t in self.tasks.lock().unwrap().drain(..) {
            t.abort();
        }
    }
}

/// The controller's side: the simulated arm, counting the commands it executes, with the
/// link cut right after command number `cut_after` executes (its answer is lost).
struct Severing<R> {
    inner: R,
    executed: Arc<AtomicUsize>,
    cut_after: usize,
    link: Arc<Mutex<Option<Link>>>,
}

impl<R: RobotController> Severing<R> {
    async fn run<T, F: Future<Output = RobotResult<T>> + Send>(
        executed: &AtomicUsize,
        cut_after: usize,
        link: &Mutex<Option<Link>>,
        f: F,
    ) -> RobotResult<T> {
        let r = f.await;
        if executed.fetch_add(1, AtomicOrdering::SeqCst) == cut_after
            && let Some(link) = link.lock().unwrap().as_ref()
        {
            link.cut();
        }
        r
    }
}

macro_rules! forward {
    ($($name:ident($($arg:ident: $ty:ty),*) -> $ret:ty;)*) => {
        $(
            fn $name(&mut self, $($arg: $ty),*) -> impl Future<Output = RobotResult<$ret>> + Send {
                async move { Self::run(&self.executed, self.cut_after, &self.link, self.inner.$name($($arg),*)).await }
            }
        )*
    };
}

impl<R: RobotController> RobotController for Severing<R> {
    forward! {
        state() -> RobotState;
        move_joint(target: MoveTarget) -> RobotState;
        move_linear(pose: Isometry3<f64>) -> RobotState;
        move_path(path: Vec<PathSegment>) -> RobotState;
        stop() -> RobotState;
        reset_protective_stop() -> RobotState;
        set_gripper_width(width: f64) -> GripperStatus;
        grip(force: f64) -> GripperStatus;
        gripper_status() -> GripperStatus;
        set_vacuum(on: bool) -> VacuumStatus;
        vacuum_status() -> VacuumStatus;
        tool_changer() -> ToolChangerStatus;
        lock_tool() -> ToolChangerStatus;
        unlock_tool() -> ToolChangerStatus;
    }
}

/// A simulated cell served through a cuttable link; the arm is cut after `cut_after`
/// executed commands (`usize::MAX`: never).
async fn severable_cell(scene: Scene, cut_after: usize) -> (SimCell, Arc<AtomicUsize>, RemoteArm) {
    let arm_cfg = SimArmConfig { position_noise: 0.0, rotation_noise: 0.0, ..SimArmConfig::default() };
    let cell = SimCell::new(scene, CellLayout::default(), arm_cfg).unwrap();
    let executed = Arc::new(AtomicUsize::new(0));
    let slot = Arc::new(Mutex::new(None));
    let arm = Severing { inner: cell.arm(), executed: executed.clone(), cut_after, link: slot.clone() };
    let server = serve("127.0.0.1:0".parse().unwrap(), arm, cell.camera()).await.unwrap();
    let (link, addr) = Link::open(server.addr).await;
    *slot.lock().unwrap() = Some(link);
    // The server is dropped with its link: the test's runtime ends it.
    std::mem::forget(server);
    let remote = RemoteArm::connect(&format!("http://{addr}"), DEADLINE).await.unwrap();
    (cell, executed, remote)
}

/// The cell's side of a vacuum pick that needs a tool change first.
async fn change_tool_and_pick(arm: &mut RemoteArm, pick: &PickCandidate) -> Result<AttemptOutcome, CellError> {
    let layout = CellLayout::default();
    ensure_tool(arm, &layout, ToolId::Vacuum).await?;
    execute_pick(arm, &layout, &RunnerConfig::default(), pick).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_link_cut_anywhere_in_a_tool_change_and_pick_stops_the_cell_safely() {
    let (scene, _, pick) = box_with_top_pick();
    // Uncut, the sequence picks the box: it is a real pick, and it counts the commands.
    let (_cell, executed, mut arm) = severable_cell(scene.clone(), usize::MAX).await;
    assert_eq!(change_tool_and_pick(&mut arm, &pick).await.unwrap(), AttemptOutcome::Picked);
    let total = executed.load(AtomicOrdering::SeqCst);
    assert!(total > 10, "{total} commands");
    eprintln!("cutting the link after each of {total} commands");

    for cut_after in 0..total {
        let (cell, executed, mut arm) = severable_cell(scene.clone(), cut_after).await;
        let started = Instant::now();
        let err = change_tool_and_pick(&mut arm, &pick).await.expect_err("the link was cut");
        let took = started.elapsed();
        assert!(
            matches!(err, CellError::Robot(RobotError::Comms { .. } | RobotError::Timeout { .. })),
            "cut after command {cut_after}: {err}"
        );
        assert!(took < DEADLINE * 2, "cut after command {cut_after}: the cell waited {took:?}");
        // The controller executed the commands up to the cut and nothing after it.
        assert_eq!(executed.load(AtomicOrdering::SeqCst), cut_after + 1, "cut after command {cut_after}");
        let state = cell.arm().state().await.unwrap();
        let tc = state.tool_changer;
        assert!(
            tc.locked || !tc.tool_present || tc.in_stand,
            "cut after command {cut_after}: a tool is unlocked outside its stand: {tc:?}"
        );
    }
}

/// A planner that cuts the controller link while it plans, and plans nothing.
struct CuttingPlanner {
    link_cut: Box<dyn FnMut() + Send>,
}

impl PlanSource for CuttingPlanner {
    async fn plan(
        &mut self,
        frame_id: &str,
        sequence: u64,
        _points: &[[f32; 3]],
        _options: pb::PlanOptions,
    ) -> Result<pb::FramePlan, ClientError> {
        (self.link_cut)();
        Ok(pb::FramePlan { frame_id: frame_id.into(), sequence, ..Default::default() })
    }

    async fn model_info(&mut self) -> Result<pb::ModelInfo, ClientError> {
        Ok(pb::ModelInfo::default())
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_trial_whose_controller_goes_away_reports_the_interruption() {
    let (scene, _, _) = box_with_top_pick();
    let arm_cfg = SimArmConfig { position_noise: 0.0, rotation_noise: 0.0, ..SimArmConfig::default() };
    let cell = SimCell::new(scene, CellLayout::default(), arm_cfg).unwrap();
    let server = serve("127.0.0.1:0".parse().unwrap(), cell.arm(), cell.camera()).await.unwrap();
    let (link, addr) = Link::open(server.addr).await;
    let mut robot = RemoteArm::connect(&format!("http://{addr}"), DEADLINE).await.unwrap();
    let mut camera = RemoteArm::connect(&format!("http://{addr}"), DEADLINE).await.unwrap();
    let mut planner = CuttingPlanner { link_cut: Box::new(move || link.cut()) };
    let layout = CellLayout::default();
    let config = RunnerConfig::default();
    let trial = Trial { config: &config, policy: Policy::VacuumOnly, ordering: Ordering::Greedy };
    let log = clear_table(CellParts { robot: &mut robot, camera: &mut camera, planner: &mut planner, layout: &layout }, trial, |_| {})
        .await
        .expect("an interrupted trial is a result, not an error");
    assert_eq!(log.stop, Some(StopReason::Interrupted));
    assert_eq!(log.captures, 1);
    assert!(
        log.interruption.as_deref().is_some_and(|m| m.contains("controller communication failed") || m.contains("timed out")),
        "{log:?}"
    );
    server.shutdown().await.unwrap();
}
