//! One optimisation step's forward and backward: the backbone once, then three cheap head
//! passes on detached copies of its features (parallel task, vacuum task, shared terms), the
//! task gradients at the features combined by PCGrad (or summed), and the result pushed
//! through the backbone in one backward.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Int, Tensor};
use multigrasp_geometry::Point;
use multigrasp_model::MultiGraspNet;
use multigrasp_model::geometry::PreparedBatch;
use multigrasp_model::heads::{ROW_OBJECTNESS_BG, ROW_PARALLEL_GRASPNESS, ROW_VACUUM_GRASPNESS};
use multigrasp_model::pipeline::group_seeds;
use multigrasp_model::sparse::to_vec;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Instant;

use crate::balance::{norm, scales};
use crate::config::{SeedView, TrainConfig, ViewLoss};
use crate::data::TrainSample;
use crate::error::{Result, TrainError};
use crate::loss::{
    balanced_class_weights, column, cross_entropy, index, masked_smooth_l1, matrix, scalar, smooth_l1, soft_cross_entropy,
    weighted_bce_with_logits, weighted_cross_entropy,
};
use crate::pcgrad::{Surgery, combine};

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

/// What every loss of a step reads: the batch, the backbone's features of it and the
/// per-point objectness targets.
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
    objectness: Vec<u8>,
    /// `objectness` as a column of 0.0 / 1.0.
    object_mask: Tensor<2>,
}

impl<'a> StepInputs<'a> {
    /// Voxelises the batch and runs the backbone once.
    fn forward(
        model: &'a MultiGraspNet,
        samples: &'a [TrainSample],
        batch: PreparedBatch,
        cfg: &'a TrainConfig,
        device: &'a Device,
        profile: &mut StepProfile,
    ) -> Result<Self> {
        let t = Instant::now();
        let p2v: Vec<u32> = batch.voxels.point_to_voxel().to_vec();
        let point_rows = index(&p2v, device);
        let features = model.backbone_forward_with(&batch, device, cfg.conv_ops());
        profile.backbone_forward = seconds_since(t);
        let objectness: Vec<u8> = samples.iter().flat_map(|s| s.objectness.iter().copied()).collect();
        let object_mask = column(&objectness.iter().map(|&o| f32::from(o)).collect::<Vec<_>>(), device);
        Ok(Self { model, samples, cfg, device, batch, p2v, point_rows, features, objectness, object_mask })
    }

    /// A per-point target of every sample, concatenated.
    fn cat(&self, f: fn(&TrainSample) -> &[f32]) -> Vec<f32> {
        self.samples.iter().flat_map(|s| f(s).iter().copied()).collect()
    }

    /// A detached copy of the features that collects its own gradient.
    fn leaf(&self) -> Tensor<2> {
        self.features.clone().detach().require_grad()
    }

    /// A zero gradient at the features.
    fn zero_grad(&self) -> Tensor<2> {
        Tensor::<2>::zeros(self.features.dims(), self.device)
    }

    /// Backward of `loss`: its gradient at `leaf` (zero when it does not reach it), with the
    /// parameter gradients pushed onto `sources`.
    fn backward(&self, loss: Tensor<1>, leaf: &Tensor<2>, sources: &mut Vec<GradientsParams>) -> Tensor<2> {
        let grads = loss.backward();
        let g = leaf.grad(&grads).map_or_else(|| self.zero_grad(), |g| plain(g, self.device));
        sources.push(GradientsParams::from_grads(grads, self.model));
        g
    }
}

/// Forward and backward of one batch on an autodiff `device`; the step's random stream
/// draws the refiner's training views (`cfg.seeds.view`).
pub fn compute_gradients(model: &MultiGraspNet, step: PreparedStep, cfg: &TrainConfig, device: &Device) -> Result<StepGradients> {
    let PreparedStep { samples, batch, mut rng, mut profile } = step;
    let rng = &mut rng;
    let inputs = StepInputs::forward(model, &samples, batch, cfg, device, &mut profile)?;
    let t = Instant::now();
    let mut losses = StepLosses { voxels: inputs.features.dims()[0], ..StepLosses::default() };
    let mut sources = Vec::new();
    let grad_parallel = if cfg.task.trains_parallel() { Some(parallel_task(&inputs, &mut losses, &mut sources, rng)?) } else { None };
    let grad_vacuum = if cfg.task.trains_vacuum() { Some(vacuum_task(&inputs, &mut losses, &mut sources)) } else { None };
    let grad_shared = shared_terms(&inputs, &mut losses, &mut sources);
    let upstream = upstream_gradient(&inputs, &mut losses, grad_parallel, grad_vacuum, grad_shared);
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
    rng: &mut impl Rng,
) -> Result<Tensor<2>> {
    let (w, device) = (&inputs.cfg.losses, inputs.device);
    let leaf = inputs.leaf();
    let logits = inputs.model.heads.graspable.forward(leaf.clone()).select(0, inputs.point_rows.clone());
    let z = logits.narrow(1, ROW_PARALLEL_GRASPNESS, 1);
    let graspness = weighted_bce_with_logits(
        z,
        column(&inputs.cat(|s| &s.parallel_graspness), device),
        inputs.object_mask.clone(),
        w.parallel_positive_weight,
    );
    losses.parallel_graspness = scalar(graspness.clone());
    let mut task = graspness * w.parallel_graspness;
    if let Some(r) = refiner_losses(inputs, &leaf, rng)? {
        losses.view = scalar(r.view.clone());
        losses.score = scalar(r.score.clone());
        losses.width = scalar(r.width.clone());
        losses.seeds = r.seeds;
        task = task + r.view * w.view_weight() + r.score * w.score + r.width * w.width;
    }
    Ok(inputs.backward(task, &leaf, sources))
}

/// Vacuum task: graspness map (the refiner is the geometric normal estimate). Returns its
/// gradient at the features.
fn vacuum_task(inputs: &StepInputs, losses: &mut StepLosses, sources: &mut Vec<GradientsParams>) -> Tensor<2> {
    let (w, device) = (&inputs.cfg.losses, inputs.device);
    let leaf = inputs.leaf();
    let z = inputs.model.heads.graspable.forward(leaf.clone()).select(0, inputs.point_rows.clone()).narrow(1, ROW_VACUUM_GRASPNESS, 1);
    let graspness = weighted_bce_with_logits(
        z,
        column(&inputs.cat(|s| &s.vacuum_graspness), device),
        inputs.object_mask.clone(),
        w.vacuum_positive_weight,
    );
    losses.vacuum_graspness = scalar(graspness.clone());
    inputs.backward(graspness * w.vacuum_graspness, &leaf, sources)
}

/// Shared terms: objectness through the backbone; the selector on detached features
/// (SPEC §4 trains it on the backbone's features without changing them) unless
/// `selector_trains_backbone`. Returns their gradient at the features.
fn shared_terms(inputs: &StepInputs, losses: &mut StepLosses, sources: &mut Vec<GradientsParams>) -> Tensor<2> {
    let (w, cfg, device) = (&inputs.cfg.losses, inputs.cfg, inputs.device);
    let leaf = inputs.leaf();
    let obj_logits =
        inputs.model.heads.graspable.forward(leaf.clone()).select(0, inputs.point_rows.clone()).narrow(1, ROW_OBJECTNESS_BG, 2);
    let obj = cross_entropy(obj_logits, &inputs.objectness, device);
    let selector_input = if cfg.selector_trains_backbone { leaf.clone() } else { inputs.features.clone().detach() };
    let switch = switch_loss(inputs.model, selector_input, inputs.point_rows.clone(), inputs.samples, cfg, device);
    losses.objectness = scalar(obj.clone());
    losses.switch = scalar(switch.clone());
    inputs.backward(obj * w.objectness + switch * w.switch, &leaf, sources)
}

/// The gradient pushed through the backbone: the task gradients at the features, balanced
/// (`cfg.gradient_balance`) and combined by PCGrad (or summed), plus the shared terms'.
fn upstream_gradient(
    inputs: &StepInputs,
    losses: &mut StepLosses,
    grad_parallel: Option<Tensor<2>>,
    grad_vacuum: Option<Tensor<2>>,
    grad_shared: Tensor<2>,
) -> Tensor<2> {
    let cfg = inputs.cfg;
    let grad_norms = [grad_parallel.as_ref().map_or(0.0, norm), grad_vacuum.as_ref().map_or(0.0, norm), norm(&grad_shared)];
    losses.feature_grad_norms = grad_norms;
    let [k_parallel, k_vacuum, k_shared] = scales(cfg.gradient_balance, &grad_norms);
    let grad_parallel = grad_parallel.map(|g| g * k_parallel);
    let grad_vacuum = grad_vacuum.map(|g| g * k_vacuum);
    let grad_shared = grad_shared * k_shared;
    let task_grad = match (grad_parallel, grad_vacuum) {
        (Some(p), Some(v)) if cfg.pcgrad => {
            let (g, s) = combine(p, v);
            losses.surgery = Some(s);
            g
        }
        (Some(p), Some(v)) => p + v,
        (Some(g), None) | (None, Some(g)) => g,
        (None, None) => inputs.zero_grad(),
    };
    task_grad + grad_shared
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

/// The selector's cross-entropy on `features` (detached or not, as the caller decides),
/// class-balanced when configured.
fn switch_loss(
    model: &MultiGraspNet,
    features: Tensor<2>,
    point_rows: Tensor<1, burn::tensor::Int>,
    samples: &[TrainSample],
    cfg: &TrainConfig,
    device: &Device,
) -> Tensor<1> {
    let gripper: Vec<u8> = samples.iter().flat_map(|s| s.gripper.iter().copied()).collect();
    let logits = model.heads.selector.forward(features).select(0, point_rows);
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
    let switch = switch_loss(model, features, point_rows, samples, cfg, device);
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
/// `cfg.seeds.view` chooses; `features` are the refiner's input features.
fn refiner_losses(inputs: &StepInputs, features: &Tensor<2>, rng: &mut impl Rng) -> Result<Option<RefinerLosses>> {
    let (cfg, device) = (inputs.cfg, inputs.device);
    let pc = &cfg.model.parallel;
    let (nv, bins) = (pc.num_views, pc.num_angles * pc.num_depths);
    let views = multigrasp_geometry::grasp::fibonacci_views(nv);
    let (rows, view_labels) = seed_rows(inputs)?;
    let s = rows.len();
    if s == 0 {
        return Ok(None);
    }
    let seed_features = features.clone().select(0, index(&rows, device));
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
    Ok(Some(RefinerLosses { view, score, width, seeds: s }))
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
