//! The training loop: seeded batches, Adam with cosine decay, JSON-lines loss log, periodic
//! checkpoints and exact resumption (model, optimiser moments, step).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use multigrasp_model::MultiGraspNet;
use multigrasp_model::checkpoint::{self, StorageDtype};
use multigrasp_sim::scene::SceneSplit;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::{DataSource, Task, TrainConfig};
use crate::data::{RefinerShape, SimTrainingSet, TrainSample};
use crate::error::{Result, TrainError};
use crate::graspnet::{GraspNetLayout, GraspNetTrainingSet};
use crate::step::{PreparedStep, StepGradients, StepLosses, StepProfile, compute_gradients, seconds_since, selector_gradients};

/// File names inside the output directory.
pub const FINAL_WEIGHTS: &str = "model.safetensors";
pub const LOG_FILE: &str = "train_log.jsonl";
pub const RESUME_DIR: &str = "resume";
const RESUME_WEIGHTS: &str = "model.safetensors";
const RESUME_OPTIMIZER: &str = "optimizer.bpk";
const RESUME_STATE: &str = "state.json";
/// Batches the prefetch thread may have ready ahead of the training thread.
const PREFETCH_DEPTH: usize = 2;

/// Keeps the log lines of steps before `start`: a run resumed from an older checkpoint (or
/// started afresh in the same directory) must not leave two records of one step.
fn trim_log(path: &Path, start: usize) -> Result<()> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(TrainError::io(path, e)),
    };
    let kept: String = text
        .lines()
        .filter(|line| {
            serde_json::from_str::<serde_json::Value>(line)
                .ok()
                .and_then(|v| v.get("step").and_then(serde_json::Value::as_u64))
                .is_some_and(|step| (step as usize) < start)
        })
        .flat_map(|line| [line, "\n"])
        .collect();
    if kept.len() == text.len() {
        return Ok(());
    }
    let tmp = path.with_extension("jsonl.tmp");
    std::fs::write(&tmp, kept).map_err(|e| TrainError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| TrainError::io(path, e))
}

/// Where a run stands, written with every checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct ResumeState {
    /// Next step to run.
    step: usize,
    /// Parameter ids in module visiting order (the optimiser state is keyed by them).
    param_ids: Vec<u64>,
    /// Seconds of training before this checkpoint.
    elapsed_s: f64,
    config: TrainConfig,
}

/// One line of the loss log.
#[derive(Clone, Debug, Serialize)]
pub struct LogLine {
    pub step: usize,
    pub learning_rate: f64,
    pub seconds: f64,
    #[serde(flatten)]
    pub losses: StepLosses,
    pub profile: StepProfile,
}

/// What a finished run produced.
#[derive(Clone, Debug)]
pub struct TrainReport {
    pub weights: PathBuf,
    pub steps: usize,
    pub wall_s: f64,
    pub frames: usize,
    pub last: StepLosses,
    pub first: Option<StepLosses>,
}

/// Options of one invocation that are not part of the run's identity.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Continue from `output/resume/` when it exists.
    pub resume: bool,
    /// Draw a progress bar on stderr.
    pub progress: bool,
    /// Free-form provenance appended to the checkpoint's `source` (e.g. the command line).
    pub command: String,
    /// Stop after this many steps of this invocation, saving the resume state (time-boxed
    /// sessions on small machines; `--resume` continues).
    pub stop_after: Option<usize>,
}

struct CollectIds(Vec<u64>);
impl ModuleVisitor for CollectIds {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(param.id.val());
    }
}

struct AssignIds {
    ids: Vec<u64>,
    next: usize,
}
impl ModuleMapper for AssignIds {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, _) = param.consume();
        let mut p = Param::from_tensor(tensor);
        p.id = self.ids.get(self.next).map_or(id, |&v| ParamId::from(v));
        self.next += 1;
        p
    }
}

fn param_ids(model: &MultiGraspNet) -> Vec<u64> {
    let mut c = CollectIds(Vec::new());
    model.visit(&mut c);
    c.0
}

/// Frame order of an epoch: a seeded permutation.
fn epoch_order(n: usize, seed: u64, epoch: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(epoch as u64);
    order.shuffle(&mut rng);
    order
}

/// The frames of step `step` (deterministic in the seed, so a resumed run sees the same).
fn batch_frames(n: usize, batch: usize, seed: u64, step: usize) -> Vec<usize> {
    (0..batch)
        .map(|k| {
            let global = step * batch + k;
            let (epoch, pos) = (global / n, global % n);
            epoch_order(n, seed, epoch)[pos]
        })
        .collect()
}

fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|e| TrainError::format(path, e.to_string()))?;
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text).map_err(|e| TrainError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| TrainError::io(path, e))
}

/// The `init` checkpoint's weights, checked against the run's network configuration.
fn initial_weights(cfg: &TrainConfig) -> Result<Option<multigrasp_model::StateDict>> {
    let Some(path) = &cfg.init else {
        return Ok(None);
    };
    let (dict, manifest) = checkpoint::load(path)?;
    if manifest.config != cfg.model {
        return Err(TrainError::Config {
            field: "init",
            reason: format!("{} holds a different network than `model` (use the config it was trained with)", path.display()),
        });
    }
    Ok(Some(dict))
}

fn provenance(cfg: &TrainConfig, step: usize, wall_s: f64, opts: &RunOptions) -> String {
    let init = cfg.init.as_ref().map(|p| format!(", init {}", p.display())).unwrap_or_default();
    // Only the settings the task reads: PCGrad needs two tasks, and the selector-only task
    // touches neither the balance nor the backbone.
    let pcgrad = if cfg.task == Task::Multitask { format!(", pcgrad {}", cfg.pcgrad) } else { String::new() };
    let shared = if cfg.task == Task::Selector {
        String::new()
    } else {
        format!(", balance {:?}, selector trains backbone {}", cfg.gradient_balance, cfg.selector_trains_backbone)
    };
    format!(
        "multigrasp train: task {:?}{init}{pcgrad}{shared}, selector target {:?}, \
         {step}/{} steps × batch {}, seed {}, data {}, {} points/frame, width ×{}, {:.0} s wall; {}",
        cfg.task,
        cfg.selector_target,
        cfg.steps,
        cfg.batch_size,
        cfg.seed,
        cfg.data.display(),
        cfg.model.num_points,
        cfg.model.backbone.width_multiplier,
        wall_s,
        opts.command
    )
}

/// The frames a run draws from (one value per run: the variants' sizes do not matter).
#[allow(clippy::large_enum_variant)]
enum Frames {
    Sim(SimTrainingSet),
    Graspnet(GraspNetTrainingSet),
}

impl Frames {
    fn open(cfg: &TrainConfig) -> Result<Self> {
        match &cfg.source {
            DataSource::Sim => {
                let data = SimTrainingSet::open(&cfg.data, SceneSplit::Train, cfg.max_scenes, cfg.frame_cache_capacity()?)?
                    .with_scene_cache(cfg.scene_cache_capacity()?)
                    .with_selector_target(cfg.selector_target);
                let shape = data.shape();
                if shape.num_views != cfg.model.parallel.num_views
                    || shape.num_angles != cfg.model.parallel.num_angles
                    || shape.num_depths != cfg.model.parallel.num_depths
                {
                    return Err(TrainError::Config {
                        field: "model.parallel",
                        reason: format!(
                            "the dataset's labels have {} views × {} angles × {} depths",
                            shape.num_views, shape.num_angles, shape.num_depths
                        ),
                    });
                }
                Ok(Frames::Sim(data))
            }
            DataSource::Graspnet { camera, scenes, views } => {
                let take = cfg.max_scenes.unwrap_or(scenes.len());
                let p = &cfg.model.parallel;
                Ok(Frames::Graspnet(GraspNetTrainingSet::new(
                    GraspNetLayout { root: cfg.data.clone(), camera: camera.clone() },
                    scenes.iter().take(take).flat_map(|&s| (0..*views).map(move |v| (s, v))).collect(),
                    RefinerShape { num_views: p.num_views, num_angles: p.num_angles, num_depths: p.num_depths },
                    p.max_width_m,
                )?))
            }
        }
    }

    fn len(&self) -> usize {
        match self {
            Frames::Sim(d) => d.frames().len(),
            Frames::Graspnet(d) => d.frames().len(),
        }
    }

    /// Draws and voxelises the batch of `step` (of `n` frames): a function of (seed, step)
    /// only, so the prefetch thread, a resumed run and an uninterrupted one draw the same.
    fn draw(&self, cfg: &TrainConfig, n: usize, step: usize) -> Result<PreparedStep> {
        let t = Instant::now();
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5eed_da7a);
        rng.set_stream(step as u64);
        let samples: Vec<TrainSample> =
            batch_frames(n, cfg.batch_size, cfg.seed, step).into_iter().map(|f| self.sample(f, cfg, &mut rng)).collect::<Result<_>>()?;
        PreparedStep::new(samples, rng, seconds_since(t), cfg)
    }

    fn sample(&self, index: usize, cfg: &TrainConfig, rng: &mut ChaCha8Rng) -> Result<TrainSample> {
        match self {
            Frames::Sim(d) => d.sample(index, cfg.model.num_points, &cfg.augment, &cfg.seeds, rng),
            Frames::Graspnet(d) => d.sample(index, cfg.model.num_points, &cfg.augment, &cfg.seeds, rng),
        }
    }
}

/// A run's frames, network and optimiser, and where it starts: step 0, or the step of the
/// resume state it continues from.
struct Run {
    data: Arc<Frames>,
    device: Device,
    model: MultiGraspNet,
    optim: ModuleOptimizer,
    /// The selector task's inference-mode copy of the pretrained network.
    frozen: Option<MultiGraspNet>,
    start: usize,
    /// Seconds of training before `start`.
    elapsed_before: f64,
}

impl Run {
    /// Opens the data and the output directory and builds the network (random, or `init`'s),
    /// continuing from `output/resume/` when `opts.resume` and it exists.
    fn open(cfg: &TrainConfig, opts: &RunOptions) -> Result<Self> {
        cfg.validate()?;
        let data = Arc::new(Frames::open(cfg)?);
        std::fs::create_dir_all(&cfg.output).map_err(|e| TrainError::io(&cfg.output, e))?;
        let resume_dir = cfg.output.join(RESUME_DIR);
        let device = cfg.backend.device()?.autodiff();

        let optim = AdamConfig::new().init();
        let init = initial_weights(cfg)?;
        let model = match &init {
            Some(dict) => MultiGraspNet::from_state(&cfg.model, dict, &device)?,
            None => MultiGraspNet::random(&cfg.model, cfg.seed, &device)?,
        };
        // The selector task reads features from an inference-mode copy of the pretrained network.
        let frozen = match (&init, cfg.task) {
            (Some(dict), Task::Selector) => Some(MultiGraspNet::from_state(&cfg.model, dict, &cfg.backend.device()?)?),
            _ => None,
        };
        let mut run = Run { data, device, model, optim, frozen, start: 0, elapsed_before: 0.0 };
        // A crash between the two renames of a save leaves the last state in `resume.old`.
        let old_state = cfg.output.join(format!("{RESUME_DIR}.old"));
        if !resume_dir.exists() && old_state.exists() {
            std::fs::rename(&old_state, &resume_dir).map_err(|e| TrainError::io(&old_state, e))?;
        }
        if opts.resume && resume_dir.join(RESUME_STATE).exists() {
            run = run.resume(cfg, &resume_dir)?;
        }
        Ok(run)
    }

    /// Continues from the resume state in `resume_dir`: its weights (with their parameter
    /// ids), optimiser moments, step and elapsed time.
    fn resume(mut self, cfg: &TrainConfig, resume_dir: &Path) -> Result<Self> {
        let state_path = resume_dir.join(RESUME_STATE);
        let text = std::fs::read_to_string(&state_path).map_err(|e| TrainError::io(&state_path, e))?;
        let state: ResumeState = serde_json::from_str(&text).map_err(|e| TrainError::format(&state_path, e.to_string()))?;
        // The cache sizes, the prefetch, the backend and the operations' implementation do not
        // change the run (beyond f32 rounding), so they may differ on resume.
        let saved = TrainConfig {
            frame_cache: cfg.frame_cache,
            scene_cache: cfg.scene_cache,
            fast_ops: cfg.fast_ops,
            prefetch: cfg.prefetch,
            backend: cfg.backend,
            ..state.config.clone()
        };
        if saved != *cfg {
            return Err(TrainError::Config {
                field: "resume",
                reason: format!("{} was written by a different configuration; use a new output directory", state_path.display()),
            });
        }
        let (dict, _) = checkpoint::load(&resume_dir.join(RESUME_WEIGHTS))?;
        self.model = MultiGraspNet::from_state(&cfg.model, &dict, &self.device)?.map(&mut AssignIds { ids: state.param_ids, next: 0 });
        let opt_path = resume_dir.join(RESUME_OPTIMIZER);
        self.optim = self.optim.load(&opt_path).map_err(|e| TrainError::Optimizer(format!("{}: {e:?}", opt_path.display())))?;
        self.start = state.step;
        self.elapsed_before = state.elapsed_s;
        Ok(self)
    }

    /// The gradients of step `step` on `n` frames: its batch, drawn with the step's own RNG
    /// stream (which the step's refiner views continue).
    /// The gradients of one prepared step.
    fn gradients(&self, cfg: &TrainConfig, step: PreparedStep) -> Result<StepGradients> {
        match &self.frozen {
            Some(frozen) => selector_gradients(&self.model, frozen, step, cfg, &self.device),
            None => compute_gradients(&self.model, step, cfg, &self.device),
        }
    }
}

/// The loss log and progress bar of a run's steps, and its clock.
struct StepLog {
    path: PathBuf,
    file: std::fs::File,
    bar: ProgressBar,
    t0: Instant,
    elapsed_before: f64,
}

impl StepLog {
    /// Opens the log for appending after the lines of the steps before `start`, and the bar
    /// at `start`; the clock starts.
    fn open(cfg: &TrainConfig, opts: &RunOptions, start: usize, elapsed_before: f64) -> Result<Self> {
        let path = cfg.output.join(LOG_FILE);
        trim_log(&path, start)?;
        let file = std::fs::OpenOptions::new().create(true).append(true).open(&path).map_err(|e| TrainError::io(&path, e))?;
        let bar = if opts.progress {
            ProgressBar::new(cfg.steps as u64)
        } else {
            ProgressBar::with_draw_target(Some(cfg.steps as u64), ProgressDrawTarget::hidden())
        };
        bar.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} steps, ETA {eta_precise} {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar.set_position(start as u64);
        Ok(Self { path, file, bar, t0: Instant::now(), elapsed_before })
    }

    /// Seconds of training, earlier invocations included.
    fn elapsed(&self) -> f64 {
        self.elapsed_before + self.t0.elapsed().as_secs_f64()
    }

    /// Appends step `step`'s line and advances the bar.
    fn record(&mut self, step: usize, learning_rate: f64, losses: StepLosses, profile: StepProfile) -> Result<()> {
        let line = LogLine { step, learning_rate, seconds: self.elapsed(), losses, profile };
        let json = serde_json::to_string(&line).map_err(|e| TrainError::format(&self.path, e.to_string()))?;
        writeln!(self.file, "{json}").map_err(|e| TrainError::io(&self.path, e))?;
        self.bar.set_message(format!("loss {:.3}", losses.total));
        self.bar.inc(1);
        Ok(())
    }
}

/// Writes the resume state. It is written as a set into a fresh directory and swapped in, so
/// a crash (or a full disk) mid-save leaves the previous consistent state.
struct ResumeWriter<'a> {
    cfg: &'a TrainConfig,
    opts: &'a RunOptions,
    resume_dir: PathBuf,
    partial_dir: PathBuf,
    old_dir: PathBuf,
}

impl<'a> ResumeWriter<'a> {
    fn new(cfg: &'a TrainConfig, opts: &'a RunOptions) -> Self {
        Self {
            cfg,
            opts,
            resume_dir: cfg.output.join(RESUME_DIR),
            partial_dir: cfg.output.join(format!("{RESUME_DIR}.partial")),
            old_dir: cfg.output.join(format!("{RESUME_DIR}.old")),
        }
    }

    fn save(&self, model: &MultiGraspNet, optim: &ModuleOptimizer, step: usize, elapsed: f64) -> Result<()> {
        let (cfg, partial_dir, resume_dir, old_dir) = (self.cfg, &self.partial_dir, &self.resume_dir, &self.old_dir);
        if partial_dir.exists() {
            std::fs::remove_dir_all(partial_dir).map_err(|e| TrainError::io(partial_dir, e))?;
        }
        std::fs::create_dir_all(partial_dir).map_err(|e| TrainError::io(partial_dir, e))?;
        let dict = model.state_dict()?;
        checkpoint::save(
            &partial_dir.join(RESUME_WEIGHTS),
            &dict,
            &cfg.model,
            StorageDtype::F32,
            true,
            &provenance(cfg, step, elapsed, self.opts),
        )?;
        let opt_path = partial_dir.join(RESUME_OPTIMIZER);
        optim.save(&opt_path).map_err(|e| TrainError::Optimizer(format!("{}: {e:?}", opt_path.display())))?;
        write_json(
            &partial_dir.join(RESUME_STATE),
            &ResumeState { step, param_ids: param_ids(model), elapsed_s: elapsed, config: cfg.clone() },
        )?;
        if resume_dir.exists() {
            std::fs::rename(resume_dir, old_dir).map_err(|e| TrainError::io(resume_dir, e))?;
        }
        std::fs::rename(partial_dir, resume_dir).map_err(|e| TrainError::io(resume_dir, e))?;
        if old_dir.exists() {
            std::fs::remove_dir_all(old_dir).map_err(|e| TrainError::io(old_dir, e))?;
        }
        Ok(())
    }
}

/// Trains as `cfg` says, writing into `cfg.output`.
pub fn train(cfg: &TrainConfig, opts: &RunOptions) -> Result<TrainReport> {
    let run = Run::open(cfg, opts)?;
    let mut log = StepLog::open(cfg, opts, run.start, run.elapsed_before)?;
    let n = run.data.len();
    if n == 0 {
        return Err(TrainError::NoData(format!("{} holds no training frames", cfg.data.display())));
    }
    let resume = ResumeWriter::new(cfg, opts);
    let end = opts.stop_after.map_or(cfg.steps, |k| (run.start + k).min(cfg.steps));
    let (run, first, last) = run_steps(run, cfg, &mut log, &resume, n, end)?;
    log.bar.finish();
    finish(&run, cfg, opts, &resume, Summary { wall_s: log.elapsed(), end, frames: n, first, last })
}

/// Runs steps `run.start..end`, logging each and saving the resume state every
/// `cfg.checkpoint_every` steps (but the last); returns the run with the first and last
/// steps' losses.
fn run_steps(
    mut run: Run,
    cfg: &TrainConfig,
    log: &mut StepLog,
    resume: &ResumeWriter,
    n: usize,
    end: usize,
) -> Result<(Run, Option<StepLosses>, StepLosses)> {
    let mut first = None;
    let mut last = StepLosses::default();
    let batches = cfg.prefetch.then(|| Prefetch::start(run.data.clone(), cfg.clone(), n, run.start..end));
    for step in run.start..end {
        let t_step = Instant::now();
        let prepared = match &batches {
            Some(p) => p.next()?,
            None => run.data.draw(cfg, n, step)?,
        };
        let g = run.gradients(cfg, prepared)?;
        let lr = cfg.learning_rate_at(step);
        let t = Instant::now();
        run.model = run.optim.step(lr, run.model, g.grads);
        last = g.losses;
        if first.is_none() {
            first = Some(g.losses);
        }
        let profile = StepProfile { optimizer: g.profile.optimizer + seconds_since(t), wall: seconds_since(t_step), ..g.profile };
        log.record(step, lr, g.losses, profile)?;
        let done = step + 1;
        if done % cfg.checkpoint_every == 0 && done < cfg.steps {
            resume.save(&run.model, &run.optim, done, log.elapsed())?;
        }
    }
    Ok((run, first, last))
}

/// The thread that draws and voxelises the next batches while the steps run.
struct Prefetch {
    batches: Option<std::sync::mpsc::Receiver<Result<PreparedStep>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Prefetch {
    fn start(data: Arc<Frames>, cfg: TrainConfig, n: usize, steps: std::ops::Range<usize>) -> Self {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Result<PreparedStep>>(PREFETCH_DEPTH);
        let thread = std::thread::spawn(move || {
            for step in steps {
                let batch = data.draw(&cfg, n, step);
                let failed = batch.is_err();
                // A closed channel means the training thread stopped (it reports why).
                if tx.send(batch).is_err() || failed {
                    break;
                }
            }
        });
        Self { batches: Some(rx), thread: Some(thread) }
    }

    /// The next step's batch, with the time the training thread waited for it.
    fn next(&self) -> Result<PreparedStep> {
        let t = Instant::now();
        let stopped = || TrainError::NoData("the prefetch thread stopped".into());
        let mut p = self.batches.as_ref().ok_or_else(stopped)?.recv().map_err(|_| stopped())??;
        p.profile.wait = seconds_since(t);
        Ok(p)
    }
}

impl Drop for Prefetch {
    /// Closes the channel first, so a thread blocked on a full one ends, then joins it.
    fn drop(&mut self) {
        drop(self.batches.take());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// How the steps of an invocation went.
struct Summary {
    wall_s: f64,
    /// The step the invocation stopped before.
    end: usize,
    frames: usize,
    first: Option<StepLosses>,
    last: StepLosses,
}

/// Saves the resume state and, when the run is complete, the final (f16) weights.
fn finish(run: &Run, cfg: &TrainConfig, opts: &RunOptions, resume: &ResumeWriter, s: Summary) -> Result<TrainReport> {
    let Summary { wall_s, end, frames, first, last } = s;
    if end < cfg.steps {
        resume.save(&run.model, &run.optim, end, wall_s)?;
        return Ok(TrainReport { weights: resume.resume_dir.join(RESUME_WEIGHTS), steps: end, wall_s, frames, last, first });
    }
    let weights = cfg.output.join(FINAL_WEIGHTS);
    checkpoint::save(&weights, &run.model.state_dict()?, &cfg.model, StorageDtype::F16, true, &provenance(cfg, cfg.steps, wall_s, opts))?;
    resume.save(&run.model, &run.optim, cfg.steps, wall_s)?;
    Ok(TrainReport { weights, steps: cfg.steps, wall_s, frames, last, first })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batches_cover_each_epoch_once() {
        let n = 7;
        let mut seen: Vec<usize> = (0..7).flat_map(|s| batch_frames(n, 1, 3, s)).collect();
        seen.sort();
        assert_eq!(seen, (0..7).collect::<Vec<_>>());
        assert_eq!(batch_frames(n, 2, 3, 5), batch_frames(n, 2, 3, 5));
    }

    #[test]
    fn trim_log_keeps_the_steps_before_the_resume_point() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(LOG_FILE);
        let lines: String = (0..6).map(|s| format!("{{\"step\":{s},\"total\":1.0}}\n")).collect();
        std::fs::write(&path, &lines).unwrap();
        trim_log(&path, 4).unwrap();
        let kept: Vec<String> = std::fs::read_to_string(&path).unwrap().lines().map(String::from).collect();
        assert_eq!(kept, lines.lines().take(4).map(String::from).collect::<Vec<_>>());
        trim_log(&path, 0).unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "");
        trim_log(&dir.path().join("absent.jsonl"), 3).unwrap();
    }
}
