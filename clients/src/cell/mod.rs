//! The robot cell: layout, planner answers as robot targets, switching policies and picking
//! order, the clear-the-table runner, its metrics and the Table III experiment.
pub(crate) mod candidates;
mod cli;
mod experiment;
mod layout;
mod metrics;
mod picture;
mod policy;
mod runner;

pub use candidates::PickCandidate;
pub use cli::{CellArgs, run, run_with};
pub use experiment::{ExperimentConfig, ExperimentReport, RowResult, SceneResult, SceneSet, make_scene};
pub use layout::{BaseBox, CellLayout, ParallelJaws, pointing_down};
pub use metrics::{SceneCounts, Summary};
pub use policy::{Ordering, Policy};
pub use runner::{
    AttemptLog, AttemptOutcome, CellParts, RunnerConfig, StopReason, Trial, TrialLog, clear_of_table, clear_table, ensure_tool,
    execute_pick,
};

use std::future::Future;

use multigrasp_api::v1 as pb;

use crate::planner::{ClientError, PlannerClient};
use crate::robot::RobotError;

#[derive(Debug, thiserror::Error)]
pub enum CellError {
    #[error("robot: {0}")]
    Robot(#[from] RobotError),
    #[error("planner: {0}")]
    Planner(#[from] ClientError),
    #[error("planner returned a malformed plan: {field}: {reason}")]
    BadGrasp { field: &'static str, reason: String },
    #[error("planner returned a malformed plan: {0}")]
    BadPose(#[from] crate::planner::pose::PoseError),
    #[error("cell layout: {0}")]
    Layout(String),
    #[error("simulated world: {0}")]
    Sim(#[from] multigrasp_sim::SimError),
    #[error("picture {path}: {reason}")]
    Picture { path: String, reason: String },
}

/// Where the cell gets its plans: the planner service (or a fake in tests).
pub trait PlanSource: Send {
    /// Plans one camera-frame cloud.
    fn plan(
        &mut self,
        frame_id: &str,
        sequence: u64,
        points: &[[f32; 3]],
        options: pb::PlanOptions,
    ) -> impl Future<Output = Result<pb::FramePlan, ClientError>> + Send;
    fn model_info(&mut self) -> impl Future<Output = Result<pb::ModelInfo, ClientError>> + Send;
    /// Handed each simulated trial's cell before it starts. A planner service ignores it;
    /// the ground-truth oracle (`examples/oracle_cell.rs`, the cell's ceiling) plans from it.
    fn attach_sim(&mut self, _cell: &crate::sim_arm::SimCell) {}
}

impl PlanSource for PlannerClient {
    async fn plan(
        &mut self,
        frame_id: &str,
        sequence: u64,
        points: &[[f32; 3]],
        options: pb::PlanOptions,
    ) -> Result<pb::FramePlan, ClientError> {
        self.plan_cloud(frame_id, sequence, points, options).await
    }
    async fn model_info(&mut self) -> Result<pb::ModelInfo, ClientError> {
        PlannerClient::model_info(self).await
    }
}
