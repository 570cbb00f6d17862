//! The learned planner: MultiGraspNet (`crates/model`) behind the batcher, with real
//! batching (the frames of a batch go through one `infer_batch` call), followed by the
//! shared post-processing. Instances are Euclidean clusters of objectness-positive points,
//! and the default switching policy is the selector head's per-instance vote (SPEC §3).

use std::path::PathBuf;

use multigrasp_geometry::Point;
use multigrasp_geometry::grasp::{GripperKind, ParallelGrasp, VacuumGrasp};
use multigrasp_geometry::instances::{ClusterConfig, euclidean_clusters};
use multigrasp_model::{BurnBackend, ComputePath, InferenceEngine, ModelInput, ModelOutput, MultiGraspNetConfig, WeightsOrigin};
use serde::{Deserialize, Serialize};

use crate::error::PlanError;
use crate::frame::SwitchingPolicy;
use crate::plan::{PlanOutcome, StageTimings};
use crate::planner::{BatchItem, Planner, PlannerInfo, crop_and_sample};
use crate::postprocess::{FrameCandidates, PostprocessConfig, Supports, finish};

/// The default model, trained by `multigrasp train --config configs/train/default.toml` and
/// its selector retrained by `configs/train/selector-visible-seal.toml` (commands, seeds and
/// wall times in RESULTS.md), compiled into the binary so `serve` needs no files.
pub const DEFAULT_WEIGHTS: &[u8] = include_bytes!("../../models/multigraspnet-default.safetensors");
pub const DEFAULT_MANIFEST: &str = include_str!("../../models/multigraspnet-default.manifest.json");
/// How the embedded model is named in `GetModelInfo`.
pub const DEFAULT_WEIGHTS_LABEL: &str = "embedded:models/multigraspnet-default.safetensors";

/// Where the network runs when serving (`planner.multigraspnet.backend`, `serve --backend`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ModelBackend {
    /// The fused CPU path (plain buffers, batch norm folded into the convolutions): the
    /// fastest on a CPU.
    #[default]
    Fast,
    /// The burn modules on burn's CPU backend (the reference definition).
    Cpu,
    /// The burn modules on wgpu's default adapter (builds with `--features wgpu`).
    Wgpu,
}

impl ModelBackend {
    fn compute_path(self) -> Result<ComputePath, multigrasp_model::ModelError> {
        Ok(match self {
            ModelBackend::Fast => ComputePath::Fast,
            ModelBackend::Cpu => ComputePath::Burn(BurnBackend::Cpu.device()?),
            ModelBackend::Wgpu => ComputePath::Burn(BurnBackend::Wgpu.device()?),
        })
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MultiGraspNetPlannerConfig {
    /// Where the network runs.
    pub backend: ModelBackend,
    /// Checkpoint (`.safetensors` with its manifest). Without one the embedded default
    /// model serves.
    pub weights: Option<PathBuf>,
    /// Serve seeded random weights instead of a checkpoint (tests, benchmarks of untrained
    /// widths); `GetModelInfo` reports them as untrained.
    pub random_init: bool,
    /// Width multiplier of the random network (ignored with a checkpoint).
    pub width_multiplier: f32,
    pub random_seed: u64,
    pub sample_seed: u64,
    /// Points with objectness above this belong to objects.
    pub objectness_threshold: f32,
    pub instances: ClusterConfig,
    pub postprocess: PostprocessConfig,
}

impl Default for MultiGraspNetPlannerConfig {
    fn default() -> Self {
        MultiGraspNetPlannerConfig {
            backend: ModelBackend::Fast,
            weights: None,
            random_init: false,
            width_multiplier: 1.0,
            random_seed: 0,
            sample_seed: 0,
            objectness_threshold: 0.5,
            instances: ClusterConfig::default(),
            postprocess: PostprocessConfig::default(),
        }
    }
}

impl MultiGraspNetPlannerConfig {
    /// Range checks of the planner's own parameters (the network's come with its manifest),
    /// for clouds within `max_coordinate_m`: `Err((field, reason))` names the first bad one;
    /// `postprocess` has its own [`PostprocessConfig::validate`].
    pub fn validate(&self, max_coordinate_m: f32) -> Result<(), (&'static str, String)> {
        let t = self.objectness_threshold;
        if !(t.is_finite() && (0.0..1.0).contains(&t)) {
            // At 1 or above no point is an object and every frame plans nothing.
            return Err(("objectness_threshold", format!("must be within [0, 1), got {t}")));
        }
        let w = self.width_multiplier;
        if !(w.is_finite() && w > 0.0 && w <= 8.0) {
            return Err(("width_multiplier", format!("must be within (0, 8], got {w}")));
        }
        super::analytic::grid_radius("instances.tolerance_m", self.instances.tolerance_m, max_coordinate_m)
    }
}

/// The network `config` names: random, a checkpoint, or the embedded default model.
pub fn load_engine(config: &MultiGraspNetPlannerConfig) -> Result<InferenceEngine, multigrasp_model::ModelError> {
    let path = config.backend.compute_path()?;
    match (&config.weights, config.random_init) {
        (_, true) => InferenceEngine::random(MultiGraspNetConfig::small(config.width_multiplier), config.random_seed, path),
        (Some(weights), false) => InferenceEngine::from_checkpoint(weights, path),
        (None, false) => InferenceEngine::from_checkpoint_bytes(DEFAULT_WEIGHTS, DEFAULT_MANIFEST, DEFAULT_WEIGHTS_LABEL, path),
    }
}

pub struct MultiGraspNetPlanner {
    engine: InferenceEngine,
    config: MultiGraspNetPlannerConfig,
    min_points: usize,
}

impl MultiGraspNetPlanner {
    pub fn new(config: MultiGraspNetPlannerConfig, min_points: usize) -> Result<Self, multigrasp_model::ModelError> {
        let engine = load_engine(&config)?;
        Ok(MultiGraspNetPlanner { engine, config, min_points })
    }

    fn sample_points(&self) -> usize {
        self.engine.config().num_points
    }
}

impl Planner for MultiGraspNetPlanner {
    fn info(&self) -> PlannerInfo {
        let p = self.engine.provenance();
        let origin = match &p.origin {
            WeightsOrigin::RandomInit { seed } => {
                format!("UNTRAINED: random initialisation (seed {seed}); grasps are not meaningful")
            }
            WeightsOrigin::Checkpoint { path, trained, source } => {
                format!("checkpoint {path} ({}); {source}", if *trained { "trained" } else { "untrained" })
            }
        };
        PlannerInfo {
            name: "multigraspnet".into(),
            version: p.crate_version.clone(),
            parameter_count: p.parameter_count as u64,
            grippers: GripperKind::ALL.to_vec(),
            weights_sha256: Some(p.weights_sha256.clone()),
            has_selector: true,
            default_switching: SwitchingPolicy::Learned,
            sample_points: self.sample_points(),
            provenance: format!("{} {}: {origin}", p.model, p.crate_version),
        }
    }

    fn plan_batch(&mut self, batch: &[BatchItem<'_>]) -> Vec<Result<PlanOutcome, PlanError>> {
        let mut results: Vec<Option<Result<PlanOutcome, PlanError>>> = (0..batch.len()).map(|_| None).collect();
        let mut timings: Vec<StageTimings> = vec![StageTimings::default(); batch.len()];
        // Prepare every frame; the ones that fail answer alone.
        let mut prepared: Vec<(usize, Vec<Point>)> = Vec::new();
        for (i, item) in batch.iter().enumerate() {
            let sampled =
                timings[i].time("prepare", || crop_and_sample(item.frame, self.sample_points(), self.min_points, self.config.sample_seed));
            match sampled {
                Ok(points) => prepared.push((i, points)),
                Err(e) => results[i] = Some(Err(e)),
            }
        }
        if !prepared.is_empty() {
            let inputs: Vec<ModelInput<'_>> = prepared.iter().map(|(_, pts)| ModelInput { points: pts }).collect();
            let start = std::time::Instant::now();
            let outputs = self.engine.infer_batch(&inputs);
            let inference = start.elapsed();
            match outputs {
                Err(e) => {
                    for (i, _) in &prepared {
                        results[*i] = Some(Err(PlanError::Internal(format!("model: {e}"))));
                    }
                }
                Ok(outputs) => {
                    for ((i, points), out) in prepared.into_iter().zip(outputs) {
                        let t = &mut timings[i];
                        t.stages.push(("model", inference));
                        results[i] = Some(self.finish_frame(&batch[i], points, out, t));
                    }
                }
            }
        }
        results.into_iter().map(|r| r.unwrap_or_else(|| Err(PlanError::Internal("frame left unplanned".into())))).collect()
    }
}

impl MultiGraspNetPlanner {
    /// One frame after the model: supports, instances, the grasps that are not seeded on a
    /// support (each on its seed's instance, or on a surface off the supports where the
    /// seed has none), then the shared post-processing.
    fn finish_frame(
        &self,
        item: &BatchItem<'_>,
        points: Vec<Point>,
        out: ModelOutput,
        t: &mut StageTimings,
    ) -> Result<PlanOutcome, PlanError> {
        let frame = item.frame;
        let supports = t.time("support", || Supports::of_frame(&points, &frame.known_supports, &self.config.postprocess.support));
        let instance = t.time("instances", || self.instances(&points, &out.objectness, &supports))?;
        // Grasps seeded on a support are the model planning on the table; a seed of no
        // instance needs an object's surface around it in the full cloud (not a few noisy
        // pixels above the table).
        let on_support = |s: u32| points.get(s as usize).is_none_or(|p| supports.holds_point(p));
        let unclustered: Vec<u32> = {
            let mut seeds: Vec<u32> = out.parallel_seeds.iter().chain(&out.vacuum_seeds).copied().collect();
            seeds.sort_unstable();
            seeds.dedup();
            seeds.retain(|&s| !on_support(s) && instance.get(s as usize).copied().flatten().is_none());
            seeds
        };
        let on_surface = t.time("seed_patches", || {
            let at: Vec<Point> = unclustered.iter().map(|&s| points[s as usize]).collect();
            supports.seeds_on_surfaces(&frame.points, &at)
        });
        let kept_unclustered = |s: u32| unclustered.binary_search(&s).is_ok_and(|k| on_surface[k]);
        let keep = |s: u32| match instance.get(s as usize).copied().flatten() {
            _ if on_support(s) => None,
            Some(id) => Some(Some(id)),
            None => kept_unclustered(s).then_some(None),
        };
        let parallel: Vec<_> = out
            .parallel
            .into_iter()
            .zip(&out.parallel_seeds)
            .filter_map(|(g, &s)| keep(s).map(|object_id| ParallelGrasp { object_id, ..g }))
            .collect();
        let vacuum: Vec<_> = out
            .vacuum
            .into_iter()
            .zip(&out.vacuum_seeds)
            .filter_map(|(g, &s)| keep(s).map(|object_id| VacuumGrasp { object_id, ..g }))
            .collect();
        let candidates = FrameCandidates {
            points,
            instance,
            selector: Some(out.selector),
            supports,
            parallel,
            vacuum,
            objectness: out.objectness,
            parallel_graspness: out.parallel_graspness,
            vacuum_graspness: out.vacuum_graspness,
        };
        Ok(finish(frame, candidates, SwitchingPolicy::Learned, &self.config.postprocess, item.events, t))
    }

    /// Instance of each point: Euclidean clusters of the objectness-positive points that
    /// belong to no support (a model-free mask after objectness: a model that misreads the
    /// table as an object cannot plan on it).
    fn instances(&self, points: &[Point], objectness: &[f32], supports: &Supports) -> Result<Vec<Option<u32>>, PlanError> {
        let object_idx: Vec<usize> = (0..points.len())
            .filter(|&i| objectness.get(i).is_some_and(|o| *o > self.config.objectness_threshold))
            .filter(|&i| !supports.holds_point(&points[i]))
            .collect();
        let mut instance = vec![None; points.len()];
        if object_idx.is_empty() {
            return Ok(instance);
        }
        let object_points: Vec<Point> = object_idx.iter().map(|&i| points[i]).collect();
        let clusters =
            euclidean_clusters(&object_points, &self.config.instances).map_err(|e| PlanError::Internal(format!("instances: {e}")))?;
        for (k, &i) in object_idx.iter().enumerate() {
            instance[i] = clusters.labels[k];
        }
        Ok(instance)
    }
}
