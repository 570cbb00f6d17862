//! The `Planner` trait the batcher drives, and the planners that implement it.

mod analytic;
mod multigraspnet;
mod prepare;

pub use analytic::{AnalyticConfig, AnalyticPlanner, AntipodalConfig, VacuumConfig};
pub use multigraspnet::{
    DEFAULT_MANIFEST, DEFAULT_WEIGHTS, DEFAULT_WEIGHTS_LABEL, ModelBackend, MultiGraspNetPlanner, MultiGraspNetPlannerConfig, load_engine,
};
pub(crate) use prepare::crop_and_sample;

use multigrasp_geometry::grasp::GripperKind;

use crate::config::{Config, PlannerKind};
use crate::error::PlanError;
use crate::frame::{Frame, SwitchingPolicy};
use crate::plan::{EventSink, PlanOutcome};

/// What a planner is, for `GetModelInfo` and logs.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannerInfo {
    pub name: String,
    pub version: String,
    pub parameter_count: u64,
    pub grippers: Vec<GripperKind>,
    /// sha256 of the weights file, for planners that have one.
    pub weights_sha256: Option<String>,
    /// Whether `SwitchingPolicy::Learned` is available.
    pub has_selector: bool,
    pub default_switching: SwitchingPolicy,
    /// Points sampled from each cropped frame.
    pub sample_points: usize,
    pub provenance: String,
}

impl PlannerInfo {
    /// What request validation needs to know of this planner.
    pub fn served(&self) -> multigrasp_api::Served<'_> {
        multigrasp_api::Served { planner: &self.name, grippers: &self.grippers, has_selector: self.has_selector }
    }
}

/// One frame of a batch, with the sink for its partial results.
pub struct BatchItem<'a> {
    pub frame: &'a Frame,
    pub events: &'a EventSink,
}

/// A grasp planner. One batcher worker owns it, so it may keep mutable scratch state;
/// `plan_batch` must return exactly one result per item, in order.
pub trait Planner: Send + 'static {
    fn info(&self) -> PlannerInfo;

    fn plan_batch(&mut self, batch: &[BatchItem<'_>]) -> Vec<Result<PlanOutcome, PlanError>>;
}

/// The planner the configuration asks for.
pub fn build_planner(config: &Config) -> Result<Box<dyn Planner>, multigrasp_model::ModelError> {
    let min_points = config.limits.min_points as usize;
    Ok(match config.planner.kind {
        PlannerKind::Analytic => Box::new(AnalyticPlanner::new(config.planner.analytic.clone(), min_points)),
        PlannerKind::Multigraspnet => Box::new(MultiGraspNetPlanner::new(config.planner.multigraspnet.clone(), min_points)?),
    })
}
