//! One optimisation step's forward and backward: the backbone once, then three cheap head
//! passes on detached copies of its features (parallel task, vacuum task, shared terms), the
//! task gradients at the features combined by PCGrad (or summed), and the result pushed
//! through the backbone in one backward.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use multigrasp_geometry::Point;
use multigrasp_geometry::cylinder::{CylinderQuery, cylinder_query};
use multigrasp_geometry::neighbors::KdTree;
use multigrasp_model::MultiGraspNet;
use multigrasp_model::geometry::PreparedBatch;
use multigrasp_model::heads::{
    ROW_OBJECTNESS_BG, ROW_PARALLEL_GRASPNESS, ROW_VACUUM_GRASPNESS,
};
use multigrasp_model::model::group_input;
use multigrasp_model::views::view_rotation;
use nalgebra::Matrix3;
use serde::Serialize;

use crate::balance::{norm, scales};
use crate::config::TrainConfig;
use crate::data::TrainSample;
use crate::error::{Result, TrainError};
use crate::loss::{
    balanced_class_weights, column, cross_entropy, index, masked_smooth_l1, matrix, scalar,
    smooth_l1, weighted_bce_with_logits, weighted_cross_entropy,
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

/// Gradients of one step, ready for the optimiser.
pub struct StepGradients {
    pub grads: GradientsParams,
    pub losses: StepLosses,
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

/// The batch's frames voxelised together (one sparse tensor for the backbone).
fn prepare(samples: &[TrainSample], cfg: &TrainConfig) -> Result<PreparedBatch> {
    if samples.is_empty() {
        return Err(TrainError::NoData("empty batch".into()));
    }
    let frames: Vec<&[Point]> = samples.iter().map(|s| s.points.as_slice()).collect();
    Ok(PreparedBatch::new(&frames, cfg.model.voxel_size_m)?)
}

/// Forward and backward of one batch on an autodiff `device`.
pub fn compute_gradients(
    model: &MultiGraspNet,
    samples: &[TrainSample],
    cfg: &TrainConfig,
    device: &Device,
) -> Result<StepGradients> {
    let batch = prepare(samples, cfg)?;
    let p2v: Vec<u32> = batch.voxels.point_to_voxel().to_vec();
    let point_rows = index(&p2v, device);

    let features = model.backbone_forward(&batch, device);
    let [num_voxels, channels] = features.dims();
    let w = &cfg.losses;
    let cat = |f: fn(&TrainSample) -> &[f32]| -> Vec<f32> {
        samples.iter().flat_map(|s| f(s).iter().copied()).collect()
    };
    let objectness: Vec<u8> = samples
        .iter()
        .flat_map(|s| s.objectness.iter().copied())
        .collect();
    let object_mask = column(
        &objectness.iter().map(|&o| f32::from(o)).collect::<Vec<_>>(),
        device,
    );
    let mut losses = StepLosses {
        voxels: num_voxels,
        ..StepLosses::default()
    };
    let mut sources = Vec::new();
    let zero_grad = || Tensor::<2>::zeros([num_voxels, channels], device);

    // Parallel task: graspness map and refiner.
    let grad_parallel = if cfg.task.trains_parallel() {
        let leaf = features.clone().detach().require_grad();
        let logits = model
            .heads
            .graspable
            .forward(leaf.clone())
            .select(0, point_rows.clone());
        let z = logits.narrow(1, ROW_PARALLEL_GRASPNESS, 1);
        let graspness = weighted_bce_with_logits(
            z,
            column(&cat(|s| &s.parallel_graspness), device),
            object_mask.clone(),
            w.parallel_positive_weight,
        );
        losses.parallel_graspness = scalar(graspness.clone());
        let mut task = graspness * w.parallel_graspness;
        if let Some(r) = refiner_losses(model, &batch, &p2v, samples, &leaf, cfg, device)? {
            losses.view = scalar(r.view.clone());
            losses.score = scalar(r.score.clone());
            losses.width = scalar(r.width.clone());
            losses.seeds = r.seeds;
            task = task + r.view * w.view + r.score * w.score + r.width * w.width;
        }
        let grads = task.backward();
        let g = leaf.grad(&grads).map_or_else(zero_grad, |g| plain(g, device));
        sources.push(GradientsParams::from_grads(grads, model));
        Some(g)
    } else {
        None
    };

    // Vacuum task: graspness map (the refiner is the geometric normal estimate).
    let grad_vacuum = if cfg.task.trains_vacuum() {
        let leaf = features.clone().detach().require_grad();
        let z = model
            .heads
            .graspable
            .forward(leaf.clone())
            .select(0, point_rows.clone())
            .narrow(1, ROW_VACUUM_GRASPNESS, 1);
        let graspness = weighted_bce_with_logits(
            z,
            column(&cat(|s| &s.vacuum_graspness), device),
            object_mask.clone(),
            w.vacuum_positive_weight,
        );
        losses.vacuum_graspness = scalar(graspness.clone());
        let grads = (graspness * w.vacuum_graspness).backward();
        let g = leaf.grad(&grads).map_or_else(zero_grad, |g| plain(g, device));
        sources.push(GradientsParams::from_grads(grads, model));
        Some(g)
    } else {
        None
    };

    // Shared terms: objectness through the backbone; the selector on detached features
    // (SPEC §4 trains it on the backbone's features without changing them) unless
    // `selector_trains_backbone`.
    let leaf = features.clone().detach().require_grad();
    let obj_logits = model
        .heads
        .graspable
        .forward(leaf.clone())
        .select(0, point_rows.clone())
        .narrow(1, ROW_OBJECTNESS_BG, 2);
    let obj = cross_entropy(obj_logits, &objectness, device);
    let selector_input = if cfg.selector_trains_backbone {
        leaf.clone()
    } else {
        features.clone().detach()
    };
    let switch = switch_loss(model, selector_input, point_rows, samples, cfg, device);
    losses.objectness = scalar(obj.clone());
    losses.switch = scalar(switch.clone());
    let grads = (obj * w.objectness + switch * w.switch).backward();
    let grad_shared = leaf.grad(&grads).map_or_else(zero_grad, |g| plain(g, device));
    sources.push(GradientsParams::from_grads(grads, model));

    let grad_norms = [
        grad_parallel.as_ref().map_or(0.0, norm),
        grad_vacuum.as_ref().map_or(0.0, norm),
        norm(&grad_shared),
    ];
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
        (None, None) => zero_grad(),
    };
    let upstream = task_grad + grad_shared;
    let grads = (features * upstream).sum().backward();
    sources.push(GradientsParams::from_grads(grads, model));

    losses.total = w.objectness * losses.objectness
        + w.switch * losses.switch
        + if cfg.task.trains_parallel() {
            w.parallel_graspness * losses.parallel_graspness
                + w.view * losses.view
                + w.score * losses.score
                + w.width * losses.width
        } else {
            0.0
        }
        + if cfg.task.trains_vacuum() {
            w.vacuum_graspness * losses.vacuum_graspness
        } else {
            0.0
        };
    if !losses.total.is_finite() {
        return Err(TrainError::NoData(format!(
            "loss is not finite: {losses:?}"
        )));
    }
    let mut merge = MergeGrads {
        sources,
        out: GradientsParams::new(),
    };
    model.visit(&mut merge);
    Ok(StepGradients {
        grads: merge.out,
        losses,
    })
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
    let gripper: Vec<u8> = samples
        .iter()
        .flat_map(|s| s.gripper.iter().copied())
        .collect();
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
    samples: &[TrainSample],
    cfg: &TrainConfig,
    device: &Device,
) -> Result<StepGradients> {
    let batch = prepare(samples, cfg)?;
    let point_rows = index(batch.voxels.point_to_voxel(), device);
    let features = plain(frozen.backbone_forward(&batch, &Device::flex()), device);
    let num_voxels = features.dims()[0];
    let switch = switch_loss(model, features, point_rows, samples, cfg, device);
    let value = scalar(switch.clone());
    if !value.is_finite() {
        return Err(TrainError::NoData(format!("selector loss is not finite: {value}")));
    }
    let grads = (switch * cfg.losses.switch).backward();
    Ok(StepGradients {
        grads: GradientsParams::from_grads(grads, model),
        losses: StepLosses {
            total: cfg.losses.switch * value,
            switch: value,
            voxels: num_voxels,
            ..StepLosses::default()
        },
    })
}

struct RefinerLosses {
    view: Tensor<1>,
    score: Tensor<1>,
    width: Tensor<1>,
    seeds: usize,
}

/// View, score and width losses of the teacher-forced seeds of every frame.
fn refiner_losses(
    model: &MultiGraspNet,
    batch: &PreparedBatch,
    p2v: &[u32],
    samples: &[TrainSample],
    features: &Tensor<2>,
    cfg: &TrainConfig,
    device: &Device,
) -> Result<Option<RefinerLosses>> {
    let pc = &cfg.model.parallel;
    let (nv, bins) = (pc.num_views, pc.num_angles * pc.num_depths);
    let views = multigrasp_model::views::fibonacci_views(nv);
    let cyl = &pc.cylinder;
    let query = CylinderQuery {
        radius_m: cyl.radius_m,
        hmin_m: cyl.hmin_m,
        hmax_m: cyl.hmax_m,
        num_samples: cyl.num_samples,
        normalize_xyz: true,
    };
    let mut rows = Vec::new();
    let mut view_labels = Vec::new();
    let mut score_labels = Vec::new();
    let mut width_labels = Vec::new();
    let mut members = Vec::new();
    let mut local_xyz: Vec<f32> = Vec::new();
    for (b, s) in samples.iter().enumerate() {
        let t = &s.seeds;
        if t.is_empty() {
            continue;
        }
        if t.view_graspness.len() != t.len() * nv || t.scores.len() != t.len() * bins {
            return Err(TrainError::NoData(format!(
                "seed targets of frame {b} do not match the model's {nv} views × {bins} bins"
            )));
        }
        let start = rows.len() as u32;
        let base = batch.frame_offsets[b];
        rows.extend(t.indices.iter().map(|&i| p2v[base + i as usize]));
        view_labels.extend_from_slice(&t.view_graspness);
        score_labels.extend_from_slice(&t.scores);
        width_labels.extend(t.widths.iter().map(|w| w * pc.width_label_scale));
        let seed_pts: Vec<Point> = t.indices.iter().map(|&i| s.points[i as usize]).collect();
        let rotations: Vec<Matrix3<f32>> = t
            .top_view
            .iter()
            .map(|&v| view_rotation(&views[v]))
            .collect();
        let tree = KdTree::new(&seed_pts)?;
        let g = cylinder_query(&seed_pts, &tree, &seed_pts, &rotations, &query)?;
        members.extend(g.indices.iter().map(|&m| start + m));
        local_xyz.extend(g.local_xyz.iter().flatten());
    }
    let s = rows.len();
    if s == 0 {
        return Ok(None);
    }
    let seed_features = features.clone().select(0, index(&rows, device));
    let r = &model.refiner;
    let (view_logits, residual) = r.rotation.forward(seed_features.clone());
    let view = smooth_l1(view_logits, matrix(view_labels, s, nv, device));
    let grouped = group_input(
        seed_features + residual,
        matrix(local_xyz, members.len(), 3, device),
        &members,
        device,
    );
    let swad = r.swad.forward(r.crop.forward(grouped));
    let score_pred = swad.clone().narrow(1, 0, bins);
    let width_pred = swad.narrow(1, bins, bins);
    let width_mask: Vec<f32> = score_labels
        .iter()
        .map(|&x| if x > 0.0 { 1.0 } else { 0.0 })
        .collect();
    let score = smooth_l1(score_pred, matrix(score_labels, s, bins, device));
    let width = masked_smooth_l1(
        width_pred,
        matrix(width_labels, s, bins, device),
        matrix(width_mask, s, bins, device),
    );
    Ok(Some(RefinerLosses {
        view,
        score,
        width,
        seeds: s,
    }))
}
