//! The analytic planner: geometry only, no learning. It is the product's planner until a
//! trained model ships and the baseline row of every results table after that.
//!
//! Per frame: crop and sample; find the support surfaces (RANSAC, shared with every planner:
//! `postprocess::support`) and keep the points above them;
//! cluster them into instances; estimate PCA normals; then
//! - vacuum: every object point with a planar neighbourhood facing the camera is a
//!   candidate, scored by planarity × facing;
//! - parallel: antipodal pairs — seeds spread by farthest point sampling, each paired with
//!   the points of its instance within the maximum finger opening whose normal lines both
//!   lie inside the friction cone of the closing line; scored `1.1 − μ_min` (GSNet's score
//!   convention, μ_min = tan of the larger cone angle).
//!
//! Candidates then go through the shared post-processing (collision, NMS, switching).

mod parallel;
mod vacuum;

use multigrasp_geometry::Point;
use multigrasp_geometry::grasp::GripperKind;
use multigrasp_geometry::instances::{ClusterConfig, euclidean_clusters};
use multigrasp_geometry::neighbors::KdTree;
use multigrasp_geometry::normals::{NeighbourhoodSearch, NormalConfig, NormalEstimate, estimate_normals};
use serde::{Deserialize, Serialize};

use crate::error::PlanError;
use crate::frame::{Frame, SwitchingPolicy};
use crate::plan::{EventSink, PlanOutcome, StageTimings};
use crate::planner::{BatchItem, Planner, PlannerInfo, crop_and_sample};
use crate::postprocess::{FrameCandidates, PostprocessConfig, SupportConfig, Supports, finish};
pub use parallel::AntipodalConfig;
pub use vacuum::VacuumConfig;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AnalyticConfig {
    /// Points sampled from the cropped cloud (SPEC §3 default).
    pub sample_points: usize,
    pub sample_seed: u64,
    /// Points this far above a support or more are object points, metres (the supports
    /// are `postprocess.support`'s, found even where that check is off).
    pub object_clearance_m: f32,
    pub instances: ClusterConfig,
    /// PCA neighbourhood radius for normals (SuctionNet's 0.015 m), metres.
    pub normal_radius_m: f32,
    pub vacuum: VacuumConfig,
    pub parallel: AntipodalConfig,
    pub postprocess: PostprocessConfig,
}

impl Default for AnalyticConfig {
    fn default() -> Self {
        AnalyticConfig {
            sample_points: 20_000,
            sample_seed: 0,
            object_clearance_m: 0.008,
            instances: ClusterConfig::default(),
            normal_radius_m: 0.015,
            vacuum: VacuumConfig::default(),
            parallel: AntipodalConfig::default(),
            postprocess: PostprocessConfig::default(),
        }
    }
}

/// Most cells a neighbour grid spans per axis (`multigrasp_geometry::grid`, `instances`).
const MAX_GRID_CELLS_PER_AXIS: f32 = 65_000.0;

/// A neighbour radius the grids can cover for the largest cloud the limits let in.
pub(crate) fn grid_radius(field: &'static str, v: f32, max_coordinate_m: f32) -> Result<(), (&'static str, String)> {
    crate::postprocess::positive(field, v)?;
    let smallest = 2.0 * max_coordinate_m / MAX_GRID_CELLS_PER_AXIS;
    if v < smallest {
        return Err((field, format!("{v} is below {smallest} m, the finest a cloud of ±limits.max_coordinate_m allows")));
    }
    Ok(())
}

impl AnalyticConfig {
    /// Range checks of the planner's own parameters, for clouds within `max_coordinate_m` of
    /// the camera: `Err((field, reason))` names the first bad one. Each of these, out of range,
    /// used to load and then fail every frame as INTERNAL (found by fuzzing the configuration
    /// file); `postprocess` has its own [`PostprocessConfig::validate`].
    pub fn validate(&self, max_coordinate_m: f32) -> Result<(), (&'static str, String)> {
        use crate::postprocess::positive;
        if self.sample_points == 0 {
            return Err(("sample_points", "must be at least 1".into()));
        }
        if !self.object_clearance_m.is_finite() {
            return Err(("object_clearance_m", format!("must be finite, got {}", self.object_clearance_m)));
        }
        for (field, v) in [("normal_radius_m", self.normal_radius_m), ("instances.tolerance_m", self.instances.tolerance_m)] {
            grid_radius(field, v, max_coordinate_m)?;
        }
        if self.parallel.seeds == 0 {
            return Err(("parallel.seeds", "must be at least 1".into()));
        }
        positive("parallel.max_width_m", self.parallel.max_width_m)?;
        positive("parallel.max_friction", self.parallel.max_friction)?;
        for (field, v) in [
            ("parallel.finger_clearance_m", self.parallel.finger_clearance_m),
            ("parallel.depth_m", self.parallel.depth_m),
            ("parallel.min_contact_distance_m", self.parallel.min_contact_distance_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err((field, format!("must be finite and not negative, got {v}")));
            }
        }
        positive("vacuum.max_curvature", self.vacuum.max_curvature)?;
        if !(self.vacuum.max_tilt_deg.is_finite() && self.vacuum.max_tilt_deg > 0.0 && self.vacuum.max_tilt_deg <= 180.0) {
            return Err(("vacuum.max_tilt_deg", format!("must be within (0, 180], got {}", self.vacuum.max_tilt_deg)));
        }
        Ok(())
    }
}

pub struct AnalyticPlanner {
    config: AnalyticConfig,
    min_points: usize,
}

impl AnalyticPlanner {
    /// `min_points`: fewest points a cropped frame must keep.
    pub fn new(config: AnalyticConfig, min_points: usize) -> Self {
        AnalyticPlanner { config, min_points }
    }

    pub fn plan_frame(&self, frame: &Frame, events: &EventSink) -> Result<PlanOutcome, PlanError> {
        let cfg = &self.config;
        let mut timings = StageTimings::default();
        let points = timings.time("prepare", || crop_and_sample(frame, cfg.sample_points, self.min_points, cfg.sample_seed))?;
        let n = points.len();
        let support_config = SupportConfig { enabled: true, ..cfg.postprocess.support };
        let segmentation = timings.time("support", || Supports::of_frame(&points, &frame.known_supports, &support_config));
        let object_idx: Vec<u32> = (0..n as u32).filter(|&i| segmentation.height(&points[i as usize]) > cfg.object_clearance_m).collect();
        let supports = if cfg.postprocess.support.enabled { segmentation } else { Supports::none() };
        let object_points: Vec<Point> = object_idx.iter().map(|&i| points[i as usize]).collect();
        let mut candidates = FrameCandidates {
            instance: vec![None; n],
            selector: None,
            supports,
            parallel: Vec::new(),
            vacuum: Vec::new(),
            objectness: vec![0.0; n],
            parallel_graspness: vec![0.0; n],
            vacuum_graspness: vec![0.0; n],
            points,
        };
        if !object_points.is_empty() {
            let labels = timings
                .time("instances", || euclidean_clusters(&object_points, &cfg.instances))
                .map_err(|e| PlanError::Internal(format!("instances: {e}")))?
                .labels;
            let tree = KdTree::new(&object_points).map_err(|e| PlanError::Internal(format!("kd-tree: {e}")))?;
            let normals: Vec<NormalEstimate> = timings
                .time("normals", || {
                    estimate_normals(
                        &object_points,
                        &tree,
                        &NormalConfig { search: NeighbourhoodSearch::Radius { radius_m: cfg.normal_radius_m }, ..NormalConfig::default() },
                    )
                })
                .map_err(|e| PlanError::Internal(format!("normals: {e}")))?;
            for (k, &i) in object_idx.iter().enumerate() {
                candidates.instance[i as usize] = labels[k];
                candidates.objectness[i as usize] = 1.0;
            }
            let scene = vacuum::ObjectScene { points: &object_points, normals: &normals, instance: &labels, tree: &tree };
            if frame.options.grippers.vacuum {
                let (grasps, scores) = timings.time("vacuum", || vacuum::plan(&scene, &cfg.vacuum));
                for (k, &i) in object_idx.iter().enumerate() {
                    candidates.vacuum_graspness[i as usize] = scores[k];
                }
                candidates.vacuum = grasps;
            }
            if frame.options.grippers.parallel {
                let parallel::AntipodalPlan { grasps, seed_scores } = timings.time("parallel", || parallel::plan(&scene, &cfg.parallel))?;
                for (k, s) in seed_scores {
                    candidates.parallel_graspness[object_idx[k as usize] as usize] = s;
                }
                candidates.parallel = grasps;
            }
        }
        Ok(finish(frame, candidates, SwitchingPolicy::ZScore, &cfg.postprocess, events, &mut timings))
    }
}

impl Planner for AnalyticPlanner {
    fn info(&self) -> PlannerInfo {
        PlannerInfo {
            name: "analytic".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            parameter_count: 0,
            grippers: GripperKind::ALL.to_vec(),
            weights_sha256: None,
            has_selector: false,
            default_switching: SwitchingPolicy::ZScore,
            sample_points: self.config.sample_points,
            provenance: "analytic planner, no learned parameters: RANSAC support plane, Euclidean \
                         instances, PCA planarity for vacuum, antipodal pairs scored by the friction \
                         cone for parallel"
                .into(),
        }
    }

    /// Frames of a batch run side by side: each frame's own stages use only part of the
    /// cores (sequential RANSAC and clustering), so a batch keeps them all busy.
    fn plan_batch(&mut self, batch: &[BatchItem<'_>]) -> Vec<Result<PlanOutcome, PlanError>> {
        use rayon::prelude::*;
        let this = &*self;
        batch.par_iter().map(|item| this.plan_frame(item.frame, item.events)).collect()
    }
}
