//! One optimisation step's forward and backward: the backbone once and the point heads once
//! on its detached features, then three cheap backwards from the losses to the heads'
//! logits and the refiner's seed rows (parallel task, vacuum task, shared terms), the task
//! gradients at the features balanced and combined by PCGrad (or summed) in their factored
//! form ([`crate::feature_grad`]), and the result pushed through the backbone in one
//! backward.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Int, Tensor};
use multigrasp_geometry::Point;
use multigrasp_model::MultiGraspNet;
use multigrasp_model::config::SELECTOR_CLASSES;
use multigrasp_model::geometry::PreparedBatch;
use multigrasp_model::heads::{GRASPABLE_ROWS, ROW_OBJECTNESS_BG, ROW_PARALLEL_GRASPNESS, ROW_VACUUM_GRASPNESS};
use multigrasp_model::pipeline::group_seeds;
use multigrasp_model::sparse::to_vec;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Instant;

use crate::balance::scales;
use crate::config::{SeedView, TrainConfig, ViewLoss};
use crate::data::TrainSample;
use crate::error::{Result, TrainError};
use crate::feature_grad::{FeatureGrad, HeadWeights, SeedRows, combine as combine_terms};
use crate::loss::{
    balanced_class_weights, column, cross_entropy, index, masked_smooth_l1, matrix, scalar, smooth_l1, soft_cross_entropy,
    weighted_bce_with_logits, weighted_cross_entropy,
};
use crate::pcgrad::{Surgery, combine as pcgrad_combine};

/// Loss terms of one step (unweighted) and the weighted total.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StepLosses {
    pub total: f32,
    pub objectness: f32,
    pub parallel_graspness: f32,
    pub vacuum_graspness: f32,
    pub view: f32,
    pub score: f32,
    pub width: f32,
    pub switch: f32,
    /// L2 norms of the parallel, vacuum and shared (objectness, and the selector when it
    /// trains the backbone) gradients at the backbone features, before balancing (0 for a
    /// task that is off).
    pub feature_grad_norms: [f32; 3],
    pub seeds: usize,
    pub voxels: usize,
    pub surgery: Option<Surgery>,
}

/// Wall time of the phases of one step, seconds (the step log's `profile`; the table in
/// `crates/train/BENCHMARKS.md` is their mean over a run).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StepProfile {
    /// Drawing the batch's frames: decoding, point sampling, augmentation, targets (in the
    /// prefetch thread when `prefetch` is on, overlapping the previous step).
    pub data: f64,
    /// Voxels and kernel maps of the batch (where `data` runs).
    pub voxelize: f64,
    /// The training thread waiting for the prefetched batch.
    pub wait: f64,
    /// The backbone's forward in the autodiff graph.
    pub backbone_forward: f64,
    /// The heads' forwards, losses and backwards down to the backbone features.
    pub heads: f64,
    /// The combined feature gradient through the backbone.
    pub backbone_backward: f64,
    /// Summing the gradient sets and the optimiser's update.
    pub optimizer: f64,
    /// The step's wall time on the training thread (the phases there, plus logging).
    pub wall: f64,
}

/// Seconds since `t`.
pub(crate) fn seconds_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64()
}

/// Gradients of one step, ready for the optimiser.
pub struct StepGradients {
    pub grads: GradientsParams,
    pub losses: StepLosses,
    /// The phases this step has run so far (the trainer adds data and optimiser time).
    pub profile: StepProfile,
}

/// Sums several gradient sets parameter by parameter.
struct MergeGrads {
    sources: Vec<GradientsParams>,
    out: GradientsParams,
}

impl ModuleVisitor for MergeGrads {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let mut acc: Option<Tensor<D>> = None;
        for s in &mut self.sources {
            if let Some(g) = s.remove::<D>(param.id) {
                acc = Some(match acc {
                    Some(a) => a + g,
                    None => g,
                });
            }
        }
        if let Some(a) = acc {
            self.out.register(param.id, a);
        }
    }
}

fn plain(t: Tensor<2>, device: &Device) -> Tensor<2> {
    Tensor::from_data(t.into_data(), device)
}

/// One step's input: its frames drawn and voxelised together (one sparse tensor for the
/// backbone), made by the prefetch thread while the previous step runs, or inline.
pub struct PreparedStep {
    pub samples: Vec<TrainSample>,
    pub batch: PreparedBatch,
    /// The step's random stream after drawing the frames; the refiner's views continue it.
    pub rng: ChaCha8Rng,
    /// `data` and `voxelize` filled in.
    pub profile: StepProfile,
}

impl PreparedStep {
    /// Voxelises `samples` (drawn in `data_seconds` with `rng`).
    pub fn new(samples: Vec<TrainSample>, rng: ChaCha8Rng, data_seconds: f64, cfg: &TrainConfig) -> Result<Self> {
        if samples.is_empty() {
            return Err(TrainError::NoData("empty batch".into()));
        }
        let t = Instant::now();
        let frames: Vec<&[Point]> = samples.iter().map(|s| s.points.as_slice()).collect();
        let batch = PreparedBatch::new(&frames, cfg.model.voxel_size_m)?;
        let profile = StepProfile { data: data_seconds, voxelize: seconds_since(t), ..StepProfile::default() };
        Ok(Self { samples, batch, rng, profile })
    }
}

/// Logit columns of a task's gradient at the point heads: the map predictor's rows, then
/// the selector's.
const HEAD_LOGITS: usize = GRASPABLE_ROWS + SELECTOR_CLASSES;

/// What every loss of a step reads: the batch, the backbone's features of it, the point
/// heads' logits on them and the per-point objectness targets.
struct StepInputs<'a> {
    model: &'a MultiGraspNet,
    samples: &'a [TrainSample],
    cfg: &'a TrainConfig,
    device: &'a Device,
    batch: PreparedBatch,
    /// Voxel of each point of the batch.
    p2v: Vec<u32>,
    /// `p2v` as an index tensor (voxel rows → point rows).
    point_rows: Tensor<1, Int>,
    /// The backbone's output, in the autodiff graph.
    features: Tensor<2>,
    /// The heads' logits on the detached features, in the graph of the heads' parameters
    /// only (the factored path).
    logits: Option<HeadLogits>,
    /// Both heads' weights, for the factored feature gradients.
    heads: HeadWeights,
    objectness: Vec<u8>,
    /// `objectness` as a column of 0.0 / 1.0.
    object_mask: Tensor<2>,
}

/// Where the tasks' backwards stop, and so how their gradients at the features are kept.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HeadsPath {
    /// At the heads' logits and the seed rows; the gradients stay factored
    /// ([`FeatureGrad::Factored`]).
    Factored,
    /// At a copy of the features per task, through burn's graph of the heads; the gradients
    /// are formed (the reference path, `--no-fast-ops`).
    Dense,
}

impl HeadsPath {
    /// The factored path with the fast operations, the dense one on the reference path.
    pub fn of(cfg: &TrainConfig) -> Self {
        if cfg.fast_ops { Self::Factored } else { Self::Dense }
    }
}

/// The point heads' logits on the detached features.
struct HeadLogits {
    /// The map predictor's, `[voxels, 4]`.
    graspable: Tensor<2>,
    /// The selector's, `[voxels, 3]`.
    selector: Tensor<2>,
}

/// One task's leaves: what its loss is computed from and where its backward stops.
struct TaskLeaves {
    /// The map predictor's logits `[voxels, 4]`.
    graspable: Tensor<2>,
    /// The dense path: the copy of the features the logits were computed from.
    features: Option<Tensor<2>>,
}

/// The sum over the tasks of their gradients at the heads' logits (unscaled, as each task's
/// loss gives it): what the heads' own parameters are trained with.
struct HeadLogitGrads {
    graspable: Vec<f32>,
    selector: Vec<f32>,
}

impl HeadLogitGrads {
    fn add(acc: &mut Vec<f32>, g: &[f32]) {
        if acc.is_empty() {
            acc.extend_from_slice(g);
        } else {
            acc.iter_mut().zip(g).for_each(|(a, b)| *a += b);
        }
    }
}

impl<'a> StepInputs<'a> {
    /// Voxelises the batch and runs the backbone, and on the factored path the point heads
    /// once.
    fn forward(
        model: &'a MultiGraspNet,
        samples: &'a [TrainSample],
        batch: PreparedBatch,
        cfg: &'a TrainConfig,
        device: &'a Device,
        path: HeadsPath,
        profile: &mut StepProfile,
    ) -> Result<Self> {
        let t = Instant::now();
        let p2v: Vec<u32> = batch.voxels.point_to_voxel().to_vec();
        let point_rows = index(&p2v, device);
        let features = model.backbone_forward_with(&batch, device, cfg.conv_ops());
        profile.backbone_forward = seconds_since(t);
        let logits = (path == HeadsPath::Factored).then(|| {
            let detached = features.clone().detach();
            HeadLogits { graspable: model.heads.graspable.forward(detached.clone()), selector: model.heads.selector.forward(detached) }
        });
        let mut w = to_vec(model.heads.graspable.weight.val())?;
        w.extend(to_vec(model.heads.selector.weight.val())?);
        let heads = HeadWeights::new(w, HEAD_LOGITS, features.dims()[1]);
        let objectness: Vec<u8> = samples.iter().flat_map(|s| s.objectness.iter().copied()).collect();
        let object_mask = column(&objectness.iter().map(|&o| f32::from(o)).collect::<Vec<_>>(), device);
        Ok(Self { model, samples, cfg, device, batch, p2v, point_rows, features, logits, heads, objectness, object_mask })
    }

    /// A per-point target of every sample, concatenated.
    fn cat(&self, f: fn(&TrainSample) -> &[f32]) -> Vec<f32> {
        self.samples.iter().flat_map(|s| f(s).iter().copied()).collect()
    }

    /// A task's leaves: a detached copy of the map predictor's logits that collects its own
    /// gradient (factored), or of the features with the head run on it (dense).
    fn leaves(&self) -> TaskLeaves {
        match &self.logits {
            Some(l) => TaskLeaves { graspable: l.graspable.clone().detach().require_grad(), features: None },
            None => {
                let features = self.features.clone().detach().require_grad();
                TaskLeaves { graspable: self.model.heads.graspable.forward(features.clone()), features: Some(features) }
            }
        }
    }

    /// The selector's logits for a task with `leaves`: a leaf of its own (factored), or the
    /// head on the task's copy of the features when `reaches_features`, on detached ones
    /// otherwise (dense).
    fn selector_logits(&self, leaves: &TaskLeaves, reaches_features: bool) -> Tensor<2> {
        match (&self.logits, &leaves.features) {
            (Some(l), _) => l.selector.clone().detach().require_grad(),
            (None, Some(f)) if reaches_features => self.model.heads.selector.forward(f.clone()),
            (None, _) => self.model.heads.selector.forward(self.features.clone().detach()),
        }
    }

    /// The features of the feature rows `rows` for a task with `leaves`: a leaf of their own
    /// (factored), or rows of the task's copy of the features (dense).
    fn seed_features(&self, leaves: &TaskLeaves, rows: Tensor<1, Int>) -> Tensor<2> {
        match &leaves.features {
            Some(f) => f.clone().select(0, rows),
            None => self.features.clone().detach().select(0, rows).require_grad(),
        }
    }

    /// A leaf's gradient as row-major values (zeros where the loss does not reach it).
    fn leaf_grad(&self, leaf: &Tensor<2>, grads: &burn::tensor::Gradients) -> Result<Vec<f32>> {
        match leaf.grad(grads) {
            Some(g) => Ok(to_vec(g)?),
            None => Ok(vec![0.0; leaf.dims().iter().product()]),
        }
    }

    /// Backward of one task's `loss` down to its `leaves`: the parameter gradients behind
    /// them go onto `sources`, and its gradient at the features is returned. On the factored
    /// path the backward stops at the heads' logits (`leaves.graspable`, and `selector` where
    /// the task has a selector term) and the refiner's seed rows, the logit gradients go onto
    /// `head_grads`, and the selector's part counts at the features only when it
    /// `reaches_features`.
    fn task_backward(
        &self,
        loss: Tensor<1>,
        leaves: &TaskLeaves,
        selector: Option<(&Tensor<2>, bool)>,
        seeds: Option<(&Tensor<2>, &[u32])>,
        sources: &mut Vec<GradientsParams>,
        head_grads: &mut HeadLogitGrads,
    ) -> Result<FeatureGrad> {
        let grads = loss.backward();
        if let Some(features) = &leaves.features {
            let g = self.leaf_grad(features, &grads)?;
            sources.push(GradientsParams::from_grads(grads, self.model));
            return Ok(FeatureGrad::Dense(g));
        }
        let dg = self.leaf_grad(&leaves.graspable, &grads)?;
        HeadLogitGrads::add(&mut head_grads.graspable, &dg);
        let rows = dg.len() / GRASPABLE_ROWS;
        let mut logits = vec![0.0f32; rows * HEAD_LOGITS];
        for (l, g) in logits.chunks_exact_mut(HEAD_LOGITS).zip(dg.chunks_exact(GRASPABLE_ROWS)) {
            l[..GRASPABLE_ROWS].copy_from_slice(g);
        }
        if let Some((leaf, reaches_features)) = selector {
            let ds = self.leaf_grad(leaf, &grads)?;
            HeadLogitGrads::add(&mut head_grads.selector, &ds);
            if reaches_features {
                for (l, g) in logits.chunks_exact_mut(HEAD_LOGITS).zip(ds.chunks_exact(SELECTOR_CLASSES)) {
                    l[GRASPABLE_ROWS..].copy_from_slice(g);
                }
            }
        }
        let seeds = match seeds {
            Some((leaf, rows)) => Some(SeedRows::new(rows, &self.leaf_grad(leaf, &grads)?, &self.heads)),
            None => None,
        };
        sources.push(GradientsParams::from_grads(grads, self.model));
        Ok(FeatureGrad::factored(logits, seeds, &self.heads))
    }

    /// The heads' parameter gradients from the tasks' summed logit gradients on the
    /// factored path: one backward through the two 1×1 convolutions (none on the dense
    /// path, whose task backwards ran through the heads).
    fn head_parameter_gradients(&self, head_grads: HeadLogitGrads) -> GradientsParams {
        let Some(l) = &self.logits else { return GradientsParams::new() };
        let mut loss: Option<Tensor<1>> = None;
        for (logits, g, cols) in
            [(&l.graspable, head_grads.graspable, GRASPABLE_ROWS), (&l.selector, head_grads.selector, SELECTOR_CLASSES)]
        {
            if g.is_empty() {
                continue;
            }
            let rows = g.len() / cols;
            let term = (logits.clone() * matrix(g, rows, cols, self.device)).sum();
            loss = Some(match loss {
                Some(l) => l + term,
                None => term,
            });
        }
        loss.map_or_else(GradientsParams::new, |l| GradientsParams::from_grads(l.backward(), self.model))
    }
}

/// Forward and backward of one batch on an autodiff `device`; the step's random stream
/// draws the refiner's training views (`cfg.seeds.view`).
pub fn compute_gradients(model: &MultiGraspNet, step: PreparedStep, cfg: &TrainConfig, device: &Device) -> Result<StepGradients> {
    compute_gradients_on(model, step, cfg, device, HeadsPath::of(cfg))
}

/// [`compute_gradients`] on the given heads path.
pub fn compute_gradients_on(
    model: &MultiGraspNet,
    step: PreparedStep,
    cfg: &TrainConfig,
    device: &Device,
    path: HeadsPath,
) -> Result<StepGradients> {
    let PreparedStep { samples, batch, mut rng, mut profile } = step;
    let rng = &mut rng;
    let inputs = StepInputs::forward(model, &samples, batch, cfg, device, path, &mut profile)?;
    let t = Instant::now();
    let mut losses = StepLosses { voxels: inputs.features.dims()[0], ..StepLosses::default() };
    let mut sources = Vec::new();
    let mut head_grads = HeadLogitGrads { graspable: Vec::new(), selector: Vec::new() };
    let grad_parallel =
        if cfg.task.trains_parallel() { Some(parallel_task(&inputs, &mut losses, &mut sources, &mut head_grads, rng)?) } else { None };
    let grad_vacuum = if cfg.task.trains_vacuum() { Some(vacuum_task(&inputs, &mut losses, &mut sources, &mut head_grads)?) } else { None };
    let grad_shared = shared_terms(&inputs, &mut losses, &mut sources, &mut head_grads)?;
    let upstream = upstream_gradient(&inputs, &mut losses, grad_parallel, grad_vacuum, grad_shared);
    sources.push(inputs.head_parameter_gradients(head_grads));
    profile.heads = seconds_since(t);
    let t = Instant::now();
    let grads = (inputs.features * upstream).sum().backward();
    sources.push(GradientsParams::from_grads(grads, model));
    profile.backbone_backward = seconds_since(t);

    losses.total = weighted_total(cfg, &losses);
    if !losses.total.is_finite() {
        return Err(TrainError::NoData(format!("loss is not finite: {losses:?}")));
    }
    let t = Instant::now();
    let mut merge = MergeGrads { sources, out: GradientsParams::new() };
    model.visit(&mut merge);
    profile.optimizer = seconds_since(t);
    Ok(StepGradients { grads: merge.out, losses, profile })
}

/// Parallel task: graspness map and refiner. Returns its gradient at the features.
fn parallel_task(
    inputs: &StepInputs,
    losses: &mut StepLosses,
    sources: &mut Vec<GradientsParams>,
    head_grads: &mut HeadLogitGrads,
    rng: &mut impl Rng,
) -> Result<FeatureGrad> {
    let (w, device) = (&inputs.cfg.losses, inputs.device);
    let leaves = inputs.leaves();
    let z = leaves.graspable.clone().select(0, inputs.point_rows.clone()).narrow(1, ROW_PARALLEL_GRASPNESS, 1);
    let graspness = weighted_bce_with_logits(
        z,
        column(&inputs.cat(|s| &s.parallel_graspness), device),
        inputs.object_mask.clone(),
        w.parallel_positive_weight,
    );
    losses.parallel_graspness = scalar(graspness.clone());
    let mut task = graspness * w.parallel_graspness;
    let refiner = refiner_losses(inputs, &leaves, rng)?;
    if let Some(r) = &refiner {
        losses.view = scalar(r.view.clone());
        losses.score = scalar(r.score.clone());
        losses.width = scalar(r.width.clone());
        losses.seeds = r.seeds;
        task = task + r.view.clone() * w.view_weight() + r.score.clone() * w.score + r.width.clone() * w.width;
    }
    let seeds = refiner.as_ref().map(|r| (&r.features, r.rows.as_slice()));
    inputs.task_backward(task, &leaves, None, seeds, sources, head_grads)
}

/// Vacuum task: graspness map (the refiner is the geometric normal estimate). Returns its
/// gradient at the features.
fn vacuum_task(
    inputs: &StepInputs,
    losses: &mut StepLosses,
    sources: &mut Vec<GradientsParams>,
    head_grads: &mut HeadLogitGrads,
) -> Result<FeatureGrad> {
    let (w, device) = (&inputs.cfg.losses, inputs.device);
    let leaves = inputs.leaves();
    let z = leaves.graspable.clone().select(0, inputs.point_rows.clone()).narrow(1, ROW_VACUUM_GRASPNESS, 1);
    let graspness = weighted_bce_with_logits(
        z,
        column(&inputs.cat(|s| &s.vacuum_graspness), device),
        inputs.object_mask.clone(),
        w.vacuum_positive_weight,
    );
    losses.vacuum_graspness = scalar(graspness.clone());
    inputs.task_backward(graspness * w.vacuum_graspness, &leaves, None, None, sources, head_grads)
}

/// Shared terms: objectness through the backbone; the selector on detached features
/// (SPEC §4 trains it on the backbone's features without changing them) unless
/// `selector_trains_backbone`. Returns their gradient at the features.
fn shared_terms(
    inputs: &StepInputs,
    losses: &mut StepLosses,
    sources: &mut Vec<GradientsParams>,
    head_grads: &mut HeadLogitGrads,
) -> Result<FeatureGrad> {
    let (w, cfg, device) = (&inputs.cfg.losses, inputs.cfg, inputs.device);
    let leaves = inputs.leaves();
    let obj_logits = leaves.graspable.clone().select(0, inputs.point_rows.clone()).narrow(1, ROW_OBJECTNESS_BG, 2);
    let obj = cross_entropy(obj_logits, &inputs.objectness, device);
    let selector = inputs.selector_logits(&leaves, cfg.selector_trains_backbone);
    let switch = switch_loss(selector.clone(), inputs.point_rows.clone(), inputs.samples, cfg, device);
    losses.objectness = scalar(obj.clone());
    losses.switch = scalar(switch.clone());
    let loss = obj * w.objectness + switch * w.switch;
    inputs.task_backward(loss, &leaves, Some((&selector, cfg.selector_trains_backbone)), None, sources, head_grads)
}

/// The gradient pushed through the backbone: the task gradients at the features, balanced
/// (`cfg.gradient_balance`) and combined by PCGrad (or summed), plus the shared terms'.
fn upstream_gradient(
    inputs: &StepInputs,
    losses: &mut StepLosses,
    grad_parallel: Option<FeatureGrad>,
    grad_vacuum: Option<FeatureGrad>,
    grad_shared: FeatureGrad,
) -> Tensor<2> {
    let (cfg, heads) = (inputs.cfg, &inputs.heads);
    let norm = |g: &Option<FeatureGrad>| g.as_ref().map_or(0.0, |g| g.norm(heads));
    let norms64 = [norm(&grad_parallel), norm(&grad_vacuum), grad_shared.norm(heads)];
    let grad_norms = norms64.map(|n| n as f32);
    losses.feature_grad_norms = grad_norms;
    let [k_parallel, k_vacuum, k_shared] = scales(cfg.gradient_balance, &grad_norms);
    let (c_parallel, c_vacuum) = match (&grad_parallel, &grad_vacuum) {
        (Some(p), Some(v)) if cfg.pcgrad => {
            let (kp, kv) = (f64::from(k_parallel), f64::from(k_vacuum));
            let dot = p.dot(v, heads) * kp * kv;
            let ([a, b], s) = pcgrad_combine(dot, (norms64[0] * kp).powi(2), (norms64[1] * kv).powi(2));
            losses.surgery = Some(s);
            ((a * kp) as f32, (b * kv) as f32)
        }
        _ => (k_parallel, k_vacuum),
    };
    let mut terms = vec![(k_shared, &grad_shared)];
    terms.extend(grad_parallel.as_ref().map(|g| (c_parallel, g)));
    terms.extend(grad_vacuum.as_ref().map(|g| (c_vacuum, g)));
    let dims = inputs.features.dims();
    matrix(combine_terms(&terms, heads), dims[0], dims[1], inputs.device)
}

/// The weighted total of the terms of the tasks that train.
fn weighted_total(cfg: &TrainConfig, losses: &StepLosses) -> f32 {
    let w = &cfg.losses;
    w.objectness * losses.objectness
        + w.switch * losses.switch
        + if cfg.task.trains_parallel() {
            w.parallel_graspness * losses.parallel_graspness
                + w.view_weight() * losses.view
                + w.score * losses.score
                + w.width * losses.width
        } else {
            0.0
        }
        + if cfg.task.trains_vacuum() { w.vacuum_graspness * losses.vacuum_graspness } else { 0.0 }
}

/// The selector's cross-entropy on its per-voxel `logits`, class-balanced when configured.
fn switch_loss(
    logits: Tensor<2>,
    point_rows: Tensor<1, burn::tensor::Int>,
    samples: &[TrainSample],
    cfg: &TrainConfig,
    device: &Device,
) -> Tensor<1> {
    let gripper: Vec<u8> = samples.iter().flat_map(|s| s.gripper.iter().copied()).collect();
    let logits = logits.select(0, point_rows);
    if cfg.losses.balance_switch_classes {
        let weights = balanced_class_weights(&gripper, logits.dims()[1]);
        weighted_cross_entropy(logits, &gripper, &weights, device)
    } else {
        cross_entropy(logits, &gripper, device)
    }
}

/// Gradients of the selector alone (`task = "selector"`): the features come from `frozen`, a
/// copy of the pretrained network on a plain (non-autodiff) device, so the backbone runs in
/// inference mode (running batch-norm statistics, no graph) and nothing but the selector
/// moves.
pub fn selector_gradients(
    model: &MultiGraspNet,
    frozen: &MultiGraspNet,
    step: PreparedStep,
    cfg: &TrainConfig,
    device: &Device,
) -> Result<StepGradients> {
    let PreparedStep { samples, batch, mut profile, .. } = step;
    let samples = samples.as_slice();
    let t = Instant::now();
    let point_rows = index(batch.voxels.point_to_voxel(), device);
    let features = plain(frozen.backbone_forward(&batch, &device.clone().inner()), device);
    profile.backbone_forward = seconds_since(t);
    let t = Instant::now();
    let num_voxels = features.dims()[0];
    let switch = switch_loss(model.heads.selector.forward(features), point_rows, samples, cfg, device);
    let value = scalar(switch.clone());
    if !value.is_finite() {
        return Err(TrainError::NoData(format!("selector loss is not finite: {value}")));
    }
    let grads = GradientsParams::from_grads((switch * cfg.losses.switch).backward(), model);
    profile.heads = seconds_since(t);
    Ok(StepGradients {
        grads,
        losses: StepLosses { total: cfg.losses.switch * value, switch: value, voxels: num_voxels, ..StepLosses::default() },
        profile,
    })
}

struct RefinerLosses {
    view: Tensor<1>,
    score: Tensor<1>,
    width: Tensor<1>,
    seeds: usize,
    /// The seeds' features (a leaf of their own on the factored path).
    features: Tensor<2>,
    /// The feature row of each seed.
    rows: Vec<u32>,
}

/// Draws a view index with probability proportional to the min-max normalised `scores`
/// (GSNet's `torch.multinomial` over them); uniform when they are all equal.
fn sample_view(scores: &[f32], rng: &mut impl Rng) -> usize {
    let (lo, hi) = scores.iter().fold((f32::MAX, f32::MIN), |(l, h), &x| (l.min(x), h.max(x)));
    let span = hi - lo;
    if !(span > 0.0 && span.is_finite()) {
        return rng.random_range(0..scores.len());
    }
    let total: f32 = scores.iter().map(|&x| (x - lo) / span).sum();
    let mut u = rng.random::<f32>() * total;
    for (i, &x) in scores.iter().enumerate() {
        u -= (x - lo) / span;
        if u <= 0.0 {
            return i;
        }
    }
    scores.len() - 1
}

/// The voxel row of every seed of the batch, frame by frame, with the seeds' view graspness
/// labels (`num_views` per seed).
fn seed_rows(inputs: &StepInputs) -> Result<(Vec<u32>, Vec<f32>)> {
    let pc = &inputs.cfg.model.parallel;
    let (nv, bins) = (pc.num_views, pc.num_angles * pc.num_depths);
    let mut rows = Vec::new();
    let mut view_labels = Vec::new();
    for (b, s) in inputs.samples.iter().enumerate() {
        let t = &s.seeds;
        if t.is_empty() {
            continue;
        }
        let shape = t.shape();
        if shape.num_views != nv || shape.bins() != bins || t.view_graspness.len() != t.len() * nv {
            return Err(TrainError::NoData(format!("seed targets of frame {b} do not match the model's {nv} views × {bins} bins")));
        }
        let base = inputs.batch.frame_offsets[b];
        rows.extend(t.indices.iter().map(|&i| inputs.p2v[base + i as usize]));
        view_labels.extend_from_slice(&t.view_graspness);
    }
    Ok((rows, view_labels))
}

/// View, score and width losses of the seeds of every frame, each grouped along the view
/// `cfg.seeds.view` chooses, on the seeds' features from the task's `leaves`.
fn refiner_losses(inputs: &StepInputs, leaves: &TaskLeaves, rng: &mut impl Rng) -> Result<Option<RefinerLosses>> {
    let (cfg, device) = (inputs.cfg, inputs.device);
    let pc = &cfg.model.parallel;
    let (nv, bins) = (pc.num_views, pc.num_angles * pc.num_depths);
    let views = multigrasp_geometry::grasp::fibonacci_views(nv);
    let (rows, view_labels) = seed_rows(inputs)?;
    let s = rows.len();
    if s == 0 {
        return Ok(None);
    }
    let leaf = inputs.seed_features(leaves, index(&rows, device));
    let seed_features = leaf.clone();
    let r = &inputs.model.refiner;
    let (view_logits, residual) = r.rotation.forward(seed_features.clone());
    let predicted = match cfg.seeds.view {
        SeedView::Predicted => to_vec(view_logits.clone().detach())?,
        SeedView::Label | SeedView::LabelSampled => Vec::new(),
    };
    let view = match cfg.losses.view_loss {
        ViewLoss::SmoothL1 => smooth_l1(view_logits, matrix(view_labels, s, nv, device)),
        ViewLoss::SoftCrossEntropy => soft_cross_entropy(view_logits, &view_labels, device),
    };
    let mut score_labels = Vec::with_capacity(s * bins);
    let mut width_labels = Vec::with_capacity(s * bins);
    let mut members = Vec::new();
    let mut local_xyz: Vec<f32> = Vec::new();
    let mut start = 0usize;
    for sample in inputs.samples {
        let t = &sample.seeds;
        if t.is_empty() {
            continue;
        }
        let chosen: Vec<usize> = (0..t.len())
            .map(|j| match cfg.seeds.view {
                SeedView::Predicted => {
                    let row = start + j;
                    sample_view(&predicted[row * nv..(row + 1) * nv], rng)
                }
                SeedView::Label => t.top_view[j],
                SeedView::LabelSampled => sample_view(&t.view_graspness[j * nv..(j + 1) * nv], rng),
            })
            .collect();
        for (j, &v) in chosen.iter().enumerate() {
            let (scores, widths) = t.grasp_targets(j, v);
            score_labels.extend(scores);
            width_labels.extend(widths.iter().map(|w| w * pc.width_label_scale));
        }
        let seed_pts: Vec<Point> = t.indices.iter().map(|&i| sample.points[i as usize]).collect();
        let g = group_seeds(&seed_pts, &views, &chosen, &pc.cylinder)?;
        members.extend(g.indices.iter().map(|&m| start as u32 + m));
        local_xyz.extend(g.local_xyz.iter().flatten());
        start += t.len();
    }
    let local_xyz = matrix(local_xyz, members.len(), 3, device);
    let cropped = r.crop.forward_seeds(seed_features + residual, local_xyz, &members, cfg.conv_ops().on(device));
    let swad = r.swad.forward(cropped);
    let score_pred = swad.clone().narrow(1, 0, bins);
    let width_pred = swad.narrow(1, bins, bins);
    let width_mask: Vec<f32> = score_labels.iter().map(|&x| if x > 0.0 { 1.0 } else { 0.0 }).collect();
    let score = smooth_l1(score_pred, matrix(score_labels, s, bins, device));
    let width = masked_smooth_l1(width_pred, matrix(width_labels, s, bins, device), matrix(width_mask, s, bins, device));
    Ok(Some(RefinerLosses { view, score, width, seeds: s, features: leaf, rows }))
}

#[cfg(test)]
mod tests {
    use super::sample_view;
    use rand::SeedableRng;

    #[test]
    fn views_are_drawn_in_proportion_to_normalised_scores() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        // The lowest score normalises to 0 and is never drawn; 3.0 twice as often as 2.0.
        let scores = [1.0, 2.0, 3.0, 1.0];
        let mut counts = [0usize; 4];
        for _ in 0..30_000 {
            counts[sample_view(&scores, &mut rng)] += 1;
        }
        assert_eq!(counts[0] + counts[3], 0);
        let ratio = counts[2] as f64 / counts[1] as f64;
        assert!((ratio - 2.0).abs() < 0.1, "{counts:?}");
        // All equal (an untrained head): uniform over the views.
        let mut seen = [false; 5];
        for _ in 0..200 {
            seen[sample_view(&[0.5; 5], &mut rng)] = true;
        }
        assert!(seen.iter().all(|&s| s));
    }
}
