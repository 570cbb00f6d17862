//! The simulated arm over the simulated world (`multigrasp-sim`): a UR5e-like arm with a
//! motion-time model and execution noise, a tool changer with two stands and industrial
//! interlocks, grasp outcomes from the world's grasp physics with the hidden materials, the
//! picked object removed and the rest re-settled by rapier, and the cell camera.
//!
//! `SimulatedArm` and `SimCamera` are handles on one shared `World`; the physics (grasp
//! checks, settling, rendering) runs on tokio's blocking pool so async callers stay
//! responsive. Time is simulated: moves advance the world's clock, nothing sleeps.
mod config;
mod kinematics;
mod motion;
mod world;

use std::sync::{Arc, Mutex};

use multigrasp_sim::scene::Scene;
use nalgebra::{Isometry3, Point3};

pub use config::SimArmConfig;
pub use kinematics::IkConfig;
pub use motion::MotionConfig;
pub use world::{AttemptRecord, World, WorldAudit, part_kind};

use crate::cell::CellLayout;
use crate::robot::*;

/// Shared access to the simulated world.
#[derive(Clone)]
pub struct SimCell {
    world: Arc<Mutex<World>>,
}

impl SimCell {
    pub fn new(scene: Scene, layout: CellLayout, config: SimArmConfig) -> RobotResult<SimCell> {
        Ok(SimCell { world: Arc::new(Mutex::new(World::new(scene, layout, config)?)) })
    }

    pub fn arm(&self) -> SimulatedArm {
        SimulatedArm { cell: self.clone() }
    }

    pub fn camera(&self) -> SimCamera {
        SimCamera { cell: self.clone() }
    }

    /// Runs `f` on the world in tokio's blocking pool.
    async fn with<T: Send + 'static>(&self, f: impl FnOnce(&mut World) -> RobotResult<T> + Send + 'static) -> RobotResult<T> {
        let world = self.world.clone();
        tokio::task::spawn_blocking(move || {
            let mut w = world.lock().map_err(|_| RobotError::Comms { reason: "simulated world poisoned by a panic".into() })?;
            f(&mut w)
        })
        .await
        .map_err(|e| RobotError::Comms { reason: format!("simulator task failed: {e}") })?
    }

    /// Ground truth for metrics: what happened to the objects. Never used for control.
    pub fn audit(&self) -> RobotResult<WorldAudit> {
        self.lock().map(|w| w.audit())
    }

    /// Scene instances the base-frame points lie on now (metrics: which objects a planner
    /// saw). Synchronous so a runner's per-frame hook can call it.
    pub fn instances_at_now(&self, points: Vec<Point3<f64>>) -> RobotResult<Vec<Option<usize>>> {
        self.lock().map(|w| w.instances_at(&points))
    }

    /// Ground truth for a planner that may read it (the cell's oracle ceiling): the objects
    /// on the table now, and the camera's pose in the world frame. Never used for control.
    pub fn ground_truth_now(&self) -> RobotResult<(Scene, Isometry3<f32>)> {
        self.lock().map(|w| (w.scene().clone(), w.camera_world()))
    }

    fn lock(&self) -> RobotResult<std::sync::MutexGuard<'_, World>> {
        self.world.lock().map_err(|_| RobotError::Comms { reason: "simulated world poisoned by a panic".into() })
    }
}

/// The simulated arm as a `RobotController`.
#[derive(Clone)]
pub struct SimulatedArm {
    cell: SimCell,
}

impl SimulatedArm {
    pub fn cell(&self) -> &SimCell {
        &self.cell
    }
}

impl RobotController for SimulatedArm {
    async fn state(&mut self) -> RobotResult<RobotState> {
        self.cell.lock().map(|w| w.state())
    }
    async fn move_joint(&mut self, target: MoveTarget) -> RobotResult<RobotState> {
        self.cell.with(move |w| w.move_to(target, false)).await
    }
    async fn move_linear(&mut self, pose: Isometry3<f64>) -> RobotResult<RobotState> {
        self.cell.with(move |w| w.move_to(MoveTarget::Pose(pose), true)).await
    }
    async fn move_path(&mut self, path: Vec<PathSegment>) -> RobotResult<RobotState> {
        if path.is_empty() {
            return Err(RobotError::invalid("segments", "a path needs at least one segment"));
        }
        self.cell
            .with(move |w| {
                let mut last = None;
                for seg in path {
                    last = Some(w.move_to(MoveTarget::Pose(seg.pose), seg.kind == MotionKind::Linear)?);
                }
                last.ok_or_else(|| RobotError::invalid("segments", "empty"))
            })
            .await
    }
    async fn stop(&mut self) -> RobotResult<RobotState> {
        self.cell.lock().map(|mut w| w.stop())
    }
    async fn reset_protective_stop(&mut self) -> RobotResult<RobotState> {
        self.cell.lock().map(|mut w| w.reset_protective_stop())
    }
    async fn set_gripper_width(&mut self, width: f64) -> RobotResult<GripperStatus> {
        self.cell.with(move |w| w.set_gripper_width(width)).await
    }
    async fn grip(&mut self, force: f64) -> RobotResult<GripperStatus> {
        self.cell.with(move |w| w.grip(force)).await
    }
    async fn gripper_status(&mut self) -> RobotResult<GripperStatus> {
        self.cell.lock().map(|w| w.gripper_status())
    }
    async fn set_vacuum(&mut self, on: bool) -> RobotResult<VacuumStatus> {
        self.cell.with(move |w| w.set_vacuum(on)).await
    }
    async fn vacuum_status(&mut self) -> RobotResult<VacuumStatus> {
        self.cell.lock().map(|w| w.vacuum_status())
    }
    async fn tool_changer(&mut self) -> RobotResult<ToolChangerStatus> {
        self.cell.lock().map(|w| w.tool_changer())
    }
    async fn lock_tool(&mut self) -> RobotResult<ToolChangerStatus> {
        self.cell.with(|w| w.lock()).await
    }
    async fn unlock_tool(&mut self) -> RobotResult<ToolChangerStatus> {
        self.cell.with(|w| w.unlock()).await
    }
}

/// The cell camera of the simulated world.
#[derive(Clone)]
pub struct SimCamera {
    cell: SimCell,
}

impl DepthCamera for SimCamera {
    async fn capture(&mut self) -> RobotResult<CameraFrame> {
        self.cell.with(|w| w.capture()).await
    }
}
