//! The inference engine the server calls: owns the weights, runs batches of frames through
//! the shared pipeline on the fast CPU path (default, chosen by measurement: see
//! BENCHMARKS.md) or on a burn device.

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use burn::tensor::Device;
use multigrasp_geometry::Point;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::checkpoint::{self, Manifest};
use crate::config::MultiGraspNetConfig;
use crate::error::{ModelError, Result};
use crate::fast::FastNet;
use crate::model::{BurnStages, MultiGraspNet};
use crate::output::{ModelInput, ModelOutput};
use crate::pipeline::{self, StageTimes};
use crate::state::StateDict;
use multigrasp_geometry::grasp::fibonacci_views;

/// Which implementation runs the learned stages.
#[derive(Clone, Debug)]
pub enum ComputePath {
    /// Plain f32 buffers with fused sparse convolutions (fastest on CPU).
    Fast,
    /// The burn module on a device (`Device::flex()`, or a GPU device with the `wgpu`/`cuda`
    /// features).
    Burn(Device),
}

/// Where the weights came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum WeightsOrigin {
    /// Untrained: seeded random initialisation. Outputs are not meaningful grasps.
    RandomInit { seed: u64 },
    /// Loaded from a checkpoint.
    Checkpoint { path: String, trained: bool, source: String },
}

/// What the engine runs, for `GetModelInfo`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    pub model: String,
    pub crate_version: String,
    pub config: MultiGraspNetConfig,
    pub origin: WeightsOrigin,
    pub weights_sha256: String,
    pub parameter_count: usize,
}

impl Provenance {
    /// Whether the weights are trained (false for random init and untrained checkpoints).
    pub fn trained(&self) -> bool {
        matches!(self.origin, WeightsOrigin::Checkpoint { trained: true, .. })
    }
}

/// Owns a model and runs batched inference. `Send + Sync`: share it behind an `Arc`.
pub struct InferenceEngine {
    config: MultiGraspNetConfig,
    state: StateDict,
    fast: FastNet,
    burn: Option<(MultiGraspNet, Device)>,
    views: Vec<Vector3<f32>>,
    provenance: Provenance,
    schedule: BatchSchedule,
    /// Single-thread pools of the frame-parallel schedule, one per core.
    workers: Vec<rayon::ThreadPool>,
}

/// One frame's result from a frame-parallel worker: (frame index, output and its stage times).
type WorkerResult = (usize, Result<(ModelOutput, StageTimes)>);

/// How the fast path spreads a batch of frames over the cores.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BatchSchedule {
    /// One forward over the batched sparse tensor, every layer on all threads.
    Joint,
    /// Frames pulled by one single-threaded worker per core, each a forward of its own (no
    /// synchronisation inside layers, a cache-sized working set per core); a batch of one runs
    /// jointly. Outputs are identical to [`BatchSchedule::Joint`] (sparse maps never cross
    /// frames and batch norm runs on running statistics). Default: the faster one in
    /// `benches/forward.rs` (see BENCHMARKS.md).
    FrameParallel,
}

impl InferenceEngine {
    /// An engine over a state dict.
    pub fn new(config: MultiGraspNetConfig, state: StateDict, origin: WeightsOrigin, path: ComputePath) -> Result<Self> {
        config.validate()?;
        checkpoint::check_complete(&config, &state)?;
        let fast = FastNet::from_state(&config, &state)?;
        let burn = match path {
            ComputePath::Fast => None,
            ComputePath::Burn(device) => Some((MultiGraspNet::from_state(&config, &state, &device)?, device)),
        };
        let provenance = Provenance {
            model: checkpoint::MODEL_NAME.to_string(),
            crate_version: env!("CARGO_PKG_VERSION").to_string(),
            config: config.clone(),
            origin,
            weights_sha256: state.sha256(),
            parameter_count: state.num_parameters(),
        };
        let threads = rayon::current_num_threads().max(1);
        let workers = (0..threads)
            .map(|i| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(1)
                    .thread_name(move |_| format!("mg-model-{i}"))
                    .build()
                    .map_err(|e| ModelError::InvalidConfig { field: "threads", reason: format!("cannot start worker pool: {e}") })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            views: fibonacci_views(config.parallel.num_views),
            config,
            state,
            fast,
            burn,
            provenance,
            schedule: BatchSchedule::FrameParallel,
            workers,
        })
    }

    /// Untrained weights from a seed (say so to users: [`Provenance::trained`] is false).
    pub fn random(config: MultiGraspNetConfig, seed: u64, path: ComputePath) -> Result<Self> {
        let state = MultiGraspNet::random(&config, seed, &Device::flex())?.state_dict()?;
        Self::new(config, state, WeightsOrigin::RandomInit { seed }, path)
    }

    /// Loads a checkpoint written by [`checkpoint::save`] (checksums verified).
    pub fn from_checkpoint(weights: &Path, path: ComputePath) -> Result<Self> {
        let (state, manifest): (StateDict, Manifest) = checkpoint::load(weights)?;
        let origin =
            WeightsOrigin::Checkpoint { path: weights.display().to_string(), trained: manifest.trained, source: manifest.source.clone() };
        Self::new(manifest.config, state, origin, path)
    }

    /// Loads a checkpoint held in memory (e.g. the default model embedded in the server
    /// binary); `label` is reported as its path.
    pub fn from_checkpoint_bytes(weights: &[u8], manifest_json: &str, label: &str, path: ComputePath) -> Result<Self> {
        let (state, manifest) = checkpoint::load_bytes(weights, manifest_json, label)?;
        let origin = WeightsOrigin::Checkpoint { path: label.to_string(), trained: manifest.trained, source: manifest.source.clone() };
        Self::new(manifest.config, state, origin, path)
    }

    /// Runs all frames in one forward (one backbone pass over the batched sparse tensor).
    pub fn infer_batch(&self, inputs: &[ModelInput<'_>]) -> Result<Vec<ModelOutput>> {
        self.infer_batch_timed(inputs).map(|(o, _)| o)
    }

    /// [`Self::infer_batch`] with the wall time of each stage.
    pub fn infer_batch_timed(&self, inputs: &[ModelInput<'_>]) -> Result<(Vec<ModelOutput>, StageTimes)> {
        let refs: Vec<&[Point]> = inputs.iter().map(|i| i.points).collect();
        for (frame, f) in refs.iter().enumerate() {
            if f.is_empty() {
                return Err(ModelError::InvalidInput { frame, reason: "no points".into() });
            }
        }
        let mut times = StageTimes::default();
        let out = match &self.burn {
            None if self.schedule == BatchSchedule::FrameParallel && refs.len() > 1 && self.workers.len() > 1 => {
                return self.frame_parallel(&refs);
            }
            None => pipeline::forward(&self.fast, &self.config, &self.views, &refs, &mut times)?,
            Some((model, device)) => {
                let stages = BurnStages { model, device: device.clone() };
                pipeline::forward(&stages, &self.config, &self.views, &refs, &mut times)?
            }
        };
        Ok((out, times))
    }

    /// Sets the batch schedule of the fast path.
    pub fn with_schedule(mut self, schedule: BatchSchedule) -> Self {
        self.schedule = schedule;
        self
    }

    pub fn set_schedule(&mut self, schedule: BatchSchedule) {
        self.schedule = schedule;
    }

    pub fn schedule(&self) -> BatchSchedule {
        self.schedule
    }

    /// Frame-parallel forward; stage times are summed over frames (CPU time per stage).
    fn frame_parallel(&self, frames: &[&[Point]]) -> Result<(Vec<ModelOutput>, StageTimes)> {
        let next = AtomicUsize::new(0);
        let results: Vec<Vec<WorkerResult>> = std::thread::scope(|scope| {
            let handles: Vec<_> = self
                .workers
                .iter()
                .map(|pool| {
                    let next = &next;
                    scope.spawn(move || {
                        let mut done = Vec::new();
                        loop {
                            let i = next.fetch_add(1, Ordering::Relaxed);
                            let Some(frame) = frames.get(i) else { break };
                            let r = pool.install(|| {
                                let mut t = StageTimes::default();
                                pipeline::forward(&self.fast, &self.config, &self.views, &[frame], &mut t)
                                    .and_then(|mut o| o.pop().map(|o| (o, t)).ok_or_else(|| ModelError::Tensor("empty forward".into())))
                            });
                            done.push((i, r));
                        }
                        done
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap_or_default()).collect()
        });
        let mut slots: Vec<Option<ModelOutput>> = vec![None; frames.len()];
        let mut times = StageTimes::default();
        for (i, r) in results.into_iter().flatten() {
            let (o, t) = r?;
            times.add(&t);
            slots[i] = Some(o);
        }
        let outputs = slots
            .into_iter()
            .enumerate()
            .map(|(frame, o)| o.ok_or_else(|| ModelError::InvalidInput { frame, reason: "worker thread panicked".into() }))
            .collect::<Result<Vec<_>>>()?;
        Ok((outputs, times))
    }

    pub fn config(&self) -> &MultiGraspNetConfig {
        &self.config
    }

    /// Learned parameters (batch-norm statistics excluded, as PyTorch counts).
    pub fn parameter_count(&self) -> usize {
        self.provenance.parameter_count
    }

    /// Learned parameters per top-level module (`backbone.conv0p1s1`, `backbone.block1`, …).
    pub fn parameter_count_by_module(&self) -> Vec<(String, usize)> {
        parameter_count_by_module(&self.state)
    }

    pub fn weights_sha256(&self) -> String {
        self.provenance.weights_sha256.clone()
    }

    pub fn provenance(&self) -> &Provenance {
        &self.provenance
    }

    pub fn state_dict(&self) -> &StateDict {
        &self.state
    }

    /// Floating-point operations (2 per multiply-add) of each learned stage on one frame:
    /// the backbone stages (stem, block1..block8 with their resampling convs, final), the
    /// point heads and the parallel refiner at the configured seed count. Also returns the
    /// voxel count of the frame.
    pub fn flops_report(&self, points: &[Point]) -> Result<(usize, Vec<(String, u64)>)> {
        let batch = crate::geometry::PreparedBatch::new(&[points], self.config.voxel_size_m)?;
        let g = &batch.geometry;
        let mut out: Vec<(String, u64)> = self.fast.backbone_macs(g).into_iter().map(|(n, m)| (format!("backbone.{n}"), 2 * m)).collect();
        let heads = g.level_sizes[0] * self.config.backbone.out_channels * (crate::heads::GRASPABLE_ROWS + crate::config::SELECTOR_CLASSES);
        out.push(("heads".to_string(), 2 * heads as u64));
        out.push(("parallel_refiner".to_string(), 2 * self.fast.refiner_macs(self.config.sampling.num_seeds)));
        Ok((g.level_sizes[0], out))
    }

    /// The fast network (for FLOP accounting and benches).
    pub fn fast_net(&self) -> &FastNet {
        &self.fast
    }
}

/// Learned parameters grouped by module: the first two name components under `backbone`,
/// the first one elsewhere (`graspable`, `selector`, `rotation`, `crop`, `swad`).
pub fn parameter_count_by_module(state: &StateDict) -> Vec<(String, usize)> {
    let mut groups: Vec<(String, usize)> = Vec::new();
    for (name, t) in state.iter() {
        if crate::state::is_buffer(name) {
            continue;
        }
        let parts: Vec<&str> = name.split('.').collect();
        let key = if parts[0] == "backbone" && parts.len() > 2 { format!("{}.{}", parts[0], parts[1]) } else { parts[0].to_string() };
        match groups.iter_mut().find(|(k, _)| *k == key) {
            Some((_, n)) => *n += t.num_elements(),
            None => groups.push((key, t.num_elements())),
        }
    }
    groups
}
