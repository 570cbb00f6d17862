//! The model on burn's wgpu backend, here on Mesa's software Vulkan (lavapipe; any adapter
//! wgpu picks elsewhere): the inference forward matches the fast CPU path, and training steps
//! run there with the first step's loss equal to the CPU's. The test build enables the model's
//! `wgpu` feature (this crate's dev-dependency); `.ci/run` installs `mesa-vulkan-drivers`.

use multigrasp_model::{BurnBackend, ComputePath, InferenceEngine, ModelInput, MultiGraspNetConfig};
use multigrasp_sim::dataset::{DatasetConfig, DatasetWriter};
use multigrasp_sim::scene::SceneSplit;
use multigrasp_train::config::{AugmentConfig, SeedConfig};
use multigrasp_train::{RunOptions, Task, TrainConfig, train};

fn tiny_model(labels: &multigrasp_sim::labels::LabelConfig) -> MultiGraspNetConfig {
    let mut model = MultiGraspNetConfig::small(0.25);
    model.num_points = 2000;
    model.backbone.out_channels = 32;
    model.parallel.num_views = labels.num_views;
    model.parallel.num_angles = labels.num_angles;
    model.parallel.num_depths = labels.depths.len();
    model.sampling.num_seeds = 32;
    model
}

#[test]
fn wgpu_forward_matches_the_cpu_and_trains() {
    let device = BurnBackend::Wgpu.device().expect("the test build has the wgpu backend");

    // Inference: the burn module on wgpu against the fast CPU path, same weights.
    let mut cfg = MultiGraspNetConfig::small(0.25);
    cfg.backbone.out_channels = 32;
    cfg.num_points = 2000;
    let fast = InferenceEngine::random(cfg.clone(), 3, ComputePath::Fast).unwrap();
    let gpu = InferenceEngine::random(cfg, 3, ComputePath::Burn(device)).unwrap();
    let pts: Vec<[f32; 3]> = (0..2000).map(|i| [(i % 50) as f32 * 0.004, (i / 50) as f32 * 0.004, 0.6 + (i % 7) as f32 * 0.002]).collect();
    let a = &fast.infer_batch(&[ModelInput { points: &pts }]).unwrap()[0];
    let b = &gpu.infer_batch(&[ModelInput { points: &pts }]).unwrap()[0];
    assert_eq!(a.objectness.len(), b.objectness.len());
    let worst = a.objectness.iter().zip(&b.objectness).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert!(worst < 1e-3, "objectness differs by {worst} between the fast CPU path and wgpu");

    // Training: two steps on each backend from the same seed and batches.
    let data = tempfile::tempdir().unwrap();
    let dataset = DatasetConfig::preview();
    let labels = dataset.labels.clone();
    let (w, _) = DatasetWriter::create(data.path(), dataset, false).unwrap();
    w.generate(&[SceneSplit::Train], 1).unwrap();
    let first_loss = |backend: BurnBackend| {
        let out = tempfile::tempdir().unwrap();
        let cfg = TrainConfig {
            data: data.path().to_path_buf(),
            output: out.path().to_path_buf(),
            model: tiny_model(&labels),
            task: Task::Multitask,
            augment: AugmentConfig { flip_probability: 0.0, max_rotation_deg: 0.0 },
            seeds: SeedConfig { num_seeds: 16, ..SeedConfig::default() },
            steps: 2,
            checkpoint_every: 2,
            backend,
            ..TrainConfig::default()
        };
        let report = train(&cfg, &RunOptions::default()).unwrap();
        assert!(report.last.total.is_finite(), "{backend:?}: {:?}", report.last);
        report.first.unwrap().total
    };
    let (cpu, gpu) = (first_loss(BurnBackend::Cpu), first_loss(BurnBackend::Wgpu));
    assert!((cpu - gpu).abs() <= 1e-3 * cpu.abs(), "first-step loss: CPU {cpu}, wgpu {gpu}");
}
