//! A short training run on a one-frame dataset lowers the loss, writes a loadable checkpoint,
//! and resumes exactly where it stopped; the selector task fine-tunes nothing but the
//! selector of a pretrained checkpoint; the sampled crop views train the refiner too; the
//! fast operations and the prefetch thread follow the reference path.

use multigrasp_model::checkpoint;
use multigrasp_model::{ComputePath, InferenceEngine, ModelInput, MultiGraspNetConfig, WeightsOrigin};
use multigrasp_sim::dataset::{DatasetConfig, DatasetWriter};
use multigrasp_sim::labels::LabelConfig;
use multigrasp_sim::scene::SceneSplit;
use multigrasp_train::balance::GradientBalance;
use multigrasp_train::config::{AugmentConfig, SeedConfig, SeedView, ViewLoss};
use multigrasp_train::{LossWeights, RunOptions, Task, TrainConfig, train};

fn tiny_dataset(dir: &std::path::Path) -> LabelConfig {
    let cfg = DatasetConfig::preview();
    let labels = cfg.labels.clone();
    let (w, _) = DatasetWriter::create(dir, cfg, false).unwrap();
    w.generate(&[SceneSplit::Train], 1).unwrap();
    labels
}

fn tiny_config(data: &std::path::Path, out: &std::path::Path, labels: &LabelConfig) -> TrainConfig {
    let mut model = MultiGraspNetConfig::small(0.25);
    model.num_points = 3000;
    model.backbone.out_channels = 32;
    model.parallel.num_views = labels.num_views;
    model.parallel.num_angles = labels.num_angles;
    model.parallel.num_depths = labels.depths.len();
    model.sampling.num_seeds = 64;
    TrainConfig {
        data: data.to_path_buf(),
        output: out.to_path_buf(),
        model,
        task: Task::Multitask,
        pcgrad: true,
        augment: AugmentConfig { flip_probability: 0.0, max_rotation_deg: 0.0 },
        seeds: SeedConfig { num_seeds: 32, ..SeedConfig::default() },
        // The default model's view loss.
        losses: LossWeights { view_loss: ViewLoss::SoftCrossEntropy, ..LossWeights::default() },
        steps: 24,
        learning_rate: 2e-3,
        checkpoint_every: 12,
        ..TrainConfig::default()
    }
}

fn mean(v: &[f32]) -> f32 {
    v.iter().sum::<f32>() / v.len() as f32
}

/// Every line of a training log.
fn log_lines(path: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn log_totals(path: &std::path::Path) -> Vec<(usize, f32)> {
    log_lines(path).iter().map(|v| (v["step"].as_u64().unwrap() as usize, v["total"].as_f64().unwrap() as f32)).collect()
}

#[test]
fn tiny_run_lowers_the_loss_and_resumes() {
    let data = tempfile::tempdir().unwrap();
    let labels = tiny_dataset(data.path());
    let out = tempfile::tempdir().unwrap();
    let cfg = tiny_config(data.path(), out.path(), &labels);
    let report = train(&cfg, &RunOptions::default()).unwrap();
    let totals: Vec<f32> = log_totals(&out.path().join("train_log.jsonl")).iter().map(|x| x.1).collect();
    assert_eq!(totals.len(), cfg.steps);
    let (early, late) = (mean(&totals[..4]), mean(&totals[totals.len() - 4..]));
    assert!(late < 0.8 * early, "loss {early} → {late}: {totals:?}");
    // The refiner trained on every step (seeds near label points were found).
    let refiner: Vec<(u64, f64)> = log_lines(&out.path().join("train_log.jsonl"))
        .iter()
        .map(|v| (v["seeds"].as_u64().unwrap(), v["view"].as_f64().unwrap()))
        .collect();
    assert!(refiner.iter().all(|&(seeds, view)| seeds > 0 && view > 0.0), "{refiner:?}");

    // The checkpoint serves: the inference engine loads it and plans a frame.
    let engine = InferenceEngine::from_checkpoint(&report.weights, ComputePath::Fast).unwrap();
    assert!(matches!(engine.provenance().origin, WeightsOrigin::Checkpoint { trained: true, .. }));
    let pts: Vec<[f32; 3]> = (0..500).map(|i| [(i % 25) as f32 * 0.004, (i / 25) as f32 * 0.004, 0.6]).collect();
    let out_frames = engine.infer_batch(&[ModelInput { points: &pts }]).unwrap();
    assert_eq!(out_frames[0].objectness.len(), pts.len());

    // Resume: a run stopped after 12 steps and resumed gives the same steps 12..24 as the
    // uninterrupted run (same batches, same optimiser moments).
    let out2 = tempfile::tempdir().unwrap();
    let cfg2 = TrainConfig { output: out2.path().to_path_buf(), ..cfg.clone() };
    let stopped = train(&cfg2, &RunOptions { stop_after: Some(12), ..RunOptions::default() }).unwrap();
    assert_eq!(stopped.steps, 12);
    // Another configuration may not resume this state.
    let other = TrainConfig { seed: 99, ..cfg2.clone() };
    assert!(train(&other, &RunOptions { resume: true, ..RunOptions::default() }).is_err());
    train(&cfg2, &RunOptions { resume: true, ..RunOptions::default() }).unwrap();
    let resumed = log_totals(&out2.path().join("train_log.jsonl"));
    assert_eq!(resumed.iter().map(|x| x.0).collect::<Vec<_>>(), (0..cfg.steps).collect::<Vec<_>>());
    for (a, b) in totals.iter().zip(&resumed).skip(12) {
        assert!((a - b.1).abs() <= 1e-3 * a.abs().max(1.0), "{a} vs {}", b.1);
    }
}

#[test]
fn selector_task_moves_only_the_selector_and_equal_norm_trains() {
    let data = tempfile::tempdir().unwrap();
    let labels = tiny_dataset(data.path());
    let out = tempfile::tempdir().unwrap();
    // A short multitask run with equal-norm balancing gives the pretrained network.
    let base = TrainConfig {
        steps: 6,
        checkpoint_every: 6,
        gradient_balance: GradientBalance::EqualNorm,
        ..tiny_config(data.path(), out.path(), &labels)
    };
    let pretrained = train(&base, &RunOptions::default()).unwrap();
    let log = std::fs::read_to_string(out.path().join("train_log.jsonl")).unwrap();
    let first: serde_json::Value = serde_json::from_str(log.lines().next().unwrap()).unwrap();
    let norms = first["feature_grad_norms"].as_array().unwrap();
    assert!(norms.iter().all(|n| n.as_f64().unwrap() > 0.0), "{norms:?}");

    // Without `init` the selector task is refused.
    let out2 = tempfile::tempdir().unwrap();
    let selector = TrainConfig { task: Task::Selector, output: out2.path().to_path_buf(), steps: 8, checkpoint_every: 8, ..base.clone() };
    assert!(train(&selector, &RunOptions::default()).is_err());
    let selector = TrainConfig { init: Some(pretrained.weights.clone()), ..selector };
    let tuned = train(&selector, &RunOptions::default()).unwrap();
    let (before, _) = checkpoint::load(&pretrained.weights).unwrap();
    let (after, _) = checkpoint::load(&tuned.weights).unwrap();
    let mut moved = Vec::new();
    for (name, t) in before.iter() {
        let u = after.get(name).unwrap();
        if t.data != u.data {
            moved.push(name.clone());
        }
    }
    assert!(!moved.is_empty(), "the selector did not train");
    assert!(moved.iter().all(|n| n.starts_with("selector.")), "only the selector may move, batch-norm statistics included: {moved:?}");
    let totals: Vec<f32> = log_totals(&out2.path().join("train_log.jsonl")).iter().map(|x| x.1).collect();
    assert!(totals[totals.len() - 1] < totals[0], "{totals:?}");
}

#[test]
fn sampled_crop_views_train_the_refiner() {
    let data = tempfile::tempdir().unwrap();
    let labels = tiny_dataset(data.path());
    for view in [SeedView::Predicted, SeedView::LabelSampled] {
        let out = tempfile::tempdir().unwrap();
        let base = tiny_config(data.path(), out.path(), &labels);
        let cfg = TrainConfig { steps: 4, checkpoint_every: 4, seeds: SeedConfig { view, ..base.seeds.clone() }, ..base };
        train(&cfg, &RunOptions::default()).unwrap();
        let lines = log_lines(&out.path().join("train_log.jsonl"));
        assert_eq!(lines.len(), cfg.steps);
        for v in &lines {
            let (seeds, score, width) = (v["seeds"].as_u64().unwrap(), v["score"].as_f64().unwrap(), v["width"].as_f64().unwrap());
            assert!(seeds > 0 && score.is_finite() && width.is_finite() && score >= 0.0, "{view:?}: {v}");
        }
        // Some crop on some step carries a grasp target (score loss above zero).
        assert!(lines.iter().any(|v| v["score"].as_f64().unwrap() > 0.0), "{view:?}");
    }
}

/// The prefetch thread draws the very batches of the inline path (the same losses, bit for
/// bit), and the fast operations follow the reference path (burn's composed operations): the
/// same first-step loss within 1e-5 and every later step within 2 % (Adam's first steps
/// move each weight by about the learning rate whatever the gradient's size, so rounding
/// differences of 1e-6 in a gradient become differences of 1e-3 in the loss within a few
/// steps, and stay there), at batch 1 and 2.
#[test]
fn fast_ops_and_prefetch_follow_the_reference_path() {
    let data = tempfile::tempdir().unwrap();
    let labels = tiny_dataset(data.path());
    for batch_size in [1, 2] {
        let curve = |fast_ops: bool, prefetch: bool| {
            let out = tempfile::tempdir().unwrap();
            let cfg = TrainConfig {
                steps: 8,
                checkpoint_every: 8,
                batch_size,
                fast_ops,
                prefetch,
                ..tiny_config(data.path(), out.path(), &labels)
            };
            train(&cfg, &RunOptions::default()).unwrap();
            log_lines(&out.path().join("train_log.jsonl"))
                .iter()
                .map(|v| (v["voxels"].as_u64().unwrap(), v["total"].as_f64().unwrap()))
                .collect::<Vec<_>>()
        };
        let reference = curve(false, false);
        assert_eq!(curve(false, true), reference, "batch {batch_size}: prefetched batches differ");
        let fast = curve(true, true);
        assert_eq!(fast.len(), 8);
        for (step, (f, r)) in fast.iter().zip(&reference).enumerate() {
            assert_eq!(f.0, r.0, "batch {batch_size}, step {step}: voxels");
            let tolerance = if step == 0 { 1e-5 } else { 2e-2 };
            assert!((f.1 - r.1).abs() <= tolerance * r.1.abs(), "batch {batch_size}, step {step}: loss {} vs {}", f.1, r.1);
        }
    }
}

/// Every parameter gradient of one step, by parameter.
struct CollectGrads<'a> {
    grads: &'a burn::optim::GradientsParams,
    out: Vec<(String, Vec<f32>)>,
}

impl burn::module::ModuleVisitor for CollectGrads<'_> {
    fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<burn::tensor::Tensor<D>>) {
        let values = self.grads.get::<D>(param.id).map(|g| g.into_data().try_into_vec::<f32>().unwrap()).unwrap_or_default();
        self.out.push((param.id.to_string(), values));
    }
}

/// The fast path's heads (backwards stopped at the heads' logits and the seed rows, the
/// task gradients at the features kept factored) give the reference path's gradients (a
/// copy of the features per task, burn's graph through the heads): every parameter's
/// gradient and the task gradients' norms, on one batch of two frames, with PCGrad, with
/// and without the balance, and with the selector reaching the backbone or not.
#[test]
fn factored_head_gradients_match_the_dense_ones() {
    use burn::module::Module;
    use multigrasp_train::data::SimTrainingSet;
    use multigrasp_train::step::{HeadsPath, PreparedStep, compute_gradients_on};
    use rand::SeedableRng;

    let data = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    let labels = tiny_dataset(data.path());
    for (selector_trains_backbone, gradient_balance) in [(false, GradientBalance::Sum), (true, GradientBalance::EqualNorm)] {
        let cfg =
            TrainConfig { batch_size: 2, selector_trains_backbone, gradient_balance, ..tiny_config(data.path(), out.path(), &labels) };
        let set = SimTrainingSet::open(&cfg.data, SceneSplit::Train, None, std::num::NonZeroUsize::new(4).unwrap()).unwrap();
        let device = cfg.backend.device().unwrap().autodiff();
        let model = multigrasp_model::MultiGraspNet::random(&cfg.model, 7, &device).unwrap();
        let step = || {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let samples = (0..2)
                .map(|i| set.sample(i % set.frames().len(), cfg.model.num_points, &cfg.augment, &cfg.seeds, &mut rng).unwrap())
                .collect();
            PreparedStep::new(samples, rng, 0.0, &cfg).unwrap()
        };
        let factored = compute_gradients_on(&model, step(), &cfg, &device, HeadsPath::Factored).unwrap();
        let dense = compute_gradients_on(&model, step(), &cfg, &device, HeadsPath::Dense).unwrap();
        let (f, d) = (&factored.losses, &dense.losses);
        assert!((f.total - d.total).abs() <= 1e-6 * d.total.abs(), "loss {} vs {}", f.total, d.total);
        assert!(d.seeds > 0 && d.feature_grad_norms.iter().all(|&n| n > 0.0), "{d:?}");
        for (a, b) in f.feature_grad_norms.iter().zip(&d.feature_grad_norms) {
            assert!((a - b).abs() <= 1e-4 * b, "feature gradient norms {:?} vs {:?}", f.feature_grad_norms, d.feature_grad_norms);
        }
        assert_eq!(f.surgery.map(|s| s.projected), d.surgery.map(|s| s.projected));
        let collect = |g| {
            let mut c = CollectGrads { grads: g, out: Vec::new() };
            model.visit(&mut c);
            c.out
        };
        let (gf, gd) = (collect(&factored.grads), collect(&dense.grads));
        assert_eq!(gf.len(), gd.len());
        for ((id, a), (_, b)) in gf.iter().zip(&gd) {
            assert_eq!(a.len(), b.len(), "parameter {id}: one path has no gradient");
            let scale = b.iter().fold(0.0f32, |m, x| m.max(x.abs()));
            let err = a.iter().zip(b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
            assert!(err <= 1e-4 * scale + 1e-9, "parameter {id} (selector trains backbone {selector_trains_backbone}): {err} of {scale}");
        }
    }
}
