//! Training configuration (SPEC §4): every weight, rate and size of a run, with units, in
//! one serde type read from TOML (`multigrasp train --config …`).

use std::path::PathBuf;

use multigrasp_model::sparse::BackboneOps;
use multigrasp_model::{BurnBackend, MultiGraspNetConfig};
use serde::{Deserialize, Serialize};

use crate::balance::GradientBalance;
use crate::error::{Result, TrainError};

/// Which objectives a run optimises (the paper's variants).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// Both grippers (the default model).
    Multitask,
    /// Parallel gripper only (the vacuum graspness loss off).
    Parallel,
    /// Vacuum gripper only (the parallel graspness and refiner losses off).
    Vacuum,
    /// The gripper selector alone, on the frozen backbone of the `init` checkpoint (SPEC §4
    /// trains it on the pretrained backbone's features): every other weight, batch-norm
    /// statistics included, is kept as it is.
    Selector,
}

impl Task {
    pub fn trains_parallel(self) -> bool {
        matches!(self, Task::Multitask | Task::Parallel)
    }
    pub fn trains_vacuum(self) -> bool {
        matches!(self, Task::Multitask | Task::Vacuum)
    }
}

/// Loss weights of SPEC §4: L = L_obj + α·L_gr_vac + β·L_gr_par + γ·L_view + L_score +
/// δ·L_width (+ L_switch on detached backbone features).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LossWeights {
    /// α, vacuum graspness.
    pub vacuum_graspness: f32,
    /// β, parallel graspness.
    pub parallel_graspness: f32,
    /// γ, view graspness (with `view_loss = "smooth_l1"`).
    pub view: f32,
    /// How the approach-view scores are trained.
    pub view_loss: ViewLoss,
    /// Weight of the view cross-entropy (with `view_loss = "soft_cross_entropy"`).
    pub view_cross_entropy: f32,
    /// Weight of the SWAD score regression (GSNet: 1).
    pub score: f32,
    /// δ, SWAD width regression.
    pub width: f32,
    /// Weight of the objectness cross-entropy (1).
    pub objectness: f32,
    /// Weight of the gripper-selector cross-entropy (1).
    pub switch: f32,
    /// Weigh the selector's classes (background, parallel, vacuum) equally within each batch
    /// instead of by their point counts: vacuum-class points are a small minority, and an
    /// unweighted selector learns to answer "parallel" on every object.
    pub balance_switch_classes: bool,
    /// λ, positive weight of the parallel graspness BCE.
    pub parallel_positive_weight: f32,
    /// λ, positive weight of the vacuum graspness BCE.
    pub vacuum_positive_weight: f32,
}

impl LossWeights {
    /// The weight of the view term for the configured view loss.
    pub fn view_weight(&self) -> f32 {
        match self.view_loss {
            ViewLoss::SmoothL1 => self.view,
            ViewLoss::SoftCrossEntropy => self.view_cross_entropy,
        }
    }
}

impl Default for LossWeights {
    fn default() -> Self {
        Self {
            vacuum_graspness: 10.0,
            parallel_graspness: 10.0,
            view: 100.0,
            view_loss: ViewLoss::SmoothL1,
            view_cross_entropy: 1.0,
            score: 1.0,
            width: 10.0,
            objectness: 1.0,
            switch: 1.0,
            balance_switch_classes: true,
            parallel_positive_weight: 10.0,
            vacuum_positive_weight: 1.0,
        }
    }
}

/// Loss of the approach-view scores against the label's view graspness.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ViewLoss {
    /// GSNet: regress every view's normalised graspness (Smooth L1).
    #[default]
    SmoothL1,
    /// Cross-entropy of the softmax over views against the graspness row normalised to a
    /// distribution: only the argmax is used at inference, and on this dataset's sparse rows
    /// (3 % of views carry good grasps on average) the regression's argmax lands on views
    /// with a fifth of the best view's graspness.
    SoftCrossEntropy,
}

/// Data augmentation (GSNet's, with the rotation about the optical axis so the rotated
/// cloud is one a real camera could have seen).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugmentConfig {
    /// Probability of mirroring x → −x.
    pub flip_probability: f32,
    /// Rotation about the camera z axis, uniform in ±this, degrees.
    pub max_rotation_deg: f32,
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self { flip_probability: 0.5, max_rotation_deg: 30.0 }
    }
}

/// Seeds of the parallel refiner during training.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SeedConfig {
    /// Seeds per frame for the refiner losses (inference uses the model's `num_seeds`).
    pub num_seeds: usize,
    /// Label graspness above which an object point may be a seed.
    pub graspness_threshold: f32,
    /// A seed takes the grasps of its nearest label point only when that point is at most
    /// this far, m: a label grasp moved by 3 mm to a neighbouring seed already collides a
    /// third of the time (RESULTS.md). With 7 mm label points it drops 7 % of the seeds (329 of
    /// 355 on the diagnosis scene, `examples/teacher_forced.rs --max-label-distance`).
    pub max_label_distance_m: f32,
    /// The view each seed is grouped along and scored at.
    pub view: SeedView,
}

/// Which approach view a training seed's crop and score/width targets use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SeedView {
    /// The label's best view (teacher forcing).
    #[default]
    Label,
    /// Drawn from the network's own view scores, min-max normalised per seed (GSNet's
    /// ApproachNet in training), so the score head sees the views inference may pick. At
    /// this project's budget most drawn views carry no grasp and the score head learns to
    /// answer 0: a parallel model overfit on one scene scored 7.6 AP on it, against 17.0 with
    /// the label's view (both with the Smooth L1 view loss; RESULTS.md).
    Predicted,
    /// Drawn from the label's view graspness, min-max normalised per seed: every good view
    /// is trained, in proportion to how good it is (14.4 AP in the same test).
    LabelSampled,
}

impl Default for SeedConfig {
    fn default() -> Self {
        Self { num_seeds: 256, graspness_threshold: 0.1, max_label_distance_m: 0.005, view: SeedView::Label }
    }
}

/// What the gripper selector is taught to say on an object's points.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum SelectorTarget {
    /// The object's labelled class (SPEC §4: flat, non-porous objects are vacuum objects).
    #[default]
    ObjectClass,
    /// Vacuum wherever the frame's vacuum graspness target is positive somewhere on the
    /// object (a sealing cup grasp is visible), parallel elsewhere. On the simulated cell a
    /// ground-truth planner following this rule clears more than one following the labelled
    /// class (RESULTS.md, the oracle's table). Use it with `task = "selector"` on a trained
    /// checkpoint (the shipped default): trained from scratch with the whole network, the
    /// selector learned to say "cup" on every object (RESULTS.md, Table I).
    VisibleSeal,
}

/// Where the training frames come from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "format", rename_all = "snake_case", deny_unknown_fields)]
pub enum DataSource {
    /// The project's simulated dataset (`multigrasp dataset generate`), its train split.
    Sim,
    /// GraspNet-1Billion's layout (see [`crate::graspnet`]), grasp and collision labels
    /// included; it has no vacuum labels, so use `task = "parallel"`.
    Graspnet {
        /// `realsense` or `kinect`.
        camera: String,
        /// Scene numbers (GraspNet's train split is 0–99).
        scenes: Vec<u32>,
        /// Views per scene (256 in GraspNet).
        views: u32,
    },
}

/// A whole training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Dataset root written by `multigrasp dataset generate` (or a GraspNet-1Billion root).
    pub data: PathBuf,
    pub source: DataSource,
    /// Output directory: checkpoints, `train_log.jsonl`, `resume/`.
    pub output: PathBuf,
    /// The network (points per frame, width multiplier, …); saved in every checkpoint.
    pub model: MultiGraspNetConfig,
    pub task: Task,
    /// Gradient surgery between the parallel and vacuum task losses.
    pub pcgrad: bool,
    /// How the task gradients at the backbone features are weighed before PCGrad.
    pub gradient_balance: GradientBalance,
    /// Let the selector's loss train the backbone too, as a shared term beside objectness.
    /// SPEC §4 trains the selector on detached backbone features; at this project's training
    /// budget those features do not tell vacuum objects apart (RESULTS.md, selector table).
    pub selector_trains_backbone: bool,
    /// The selector's per-object target.
    pub selector_target: SelectorTarget,
    /// Start from this checkpoint's weights instead of a seeded random initialisation (its
    /// network configuration must equal `model`); required by `task = "selector"`.
    pub init: Option<PathBuf>,
    pub losses: LossWeights,
    pub augment: AugmentConfig,
    pub seeds: SeedConfig,
    /// Optimiser steps (one step = one batch).
    pub steps: usize,
    /// Frames per batch.
    pub batch_size: usize,
    /// Adam learning rate at step 0; cosine decay to `min_learning_rate` at `steps`.
    pub learning_rate: f64,
    pub min_learning_rate: f64,
    /// Model initialisation and batch order.
    pub seed: u64,
    /// Write a checkpoint (and the resume state) every this many steps.
    pub checkpoint_every: usize,
    /// Use at most this many training scenes (None: all), for the small-data table.
    pub max_scenes: Option<usize>,
    /// Decoded frames kept in memory (least recently used evicted): points and per-point
    /// labels, ≈ 6 MB for a 640×360 frame, so the default holds ≈ 0.8 GB.
    pub frame_cache: usize,
    /// Scenes whose collision masks stay decoded (least recently used evicted), shared by
    /// the scene's frames: ≈ 7 MB per scene with 7 mm label points (packed bits), so the
    /// default (the whole 240-scene training split) holds ≈ 1.7 GB.
    pub scene_cache: usize,
    /// Run the backbone's sparse convolutions as one operation on the fast CPU kernels with a
    /// hand-written backward (`multigrasp_model::fast_ops`); `false` composes them from
    /// burn's operations, the reference (`--no-fast-ops`). Same results up to f32 rounding.
    pub fast_ops: bool,
    /// Draw and voxelise the next batches in a second thread while a step runs
    /// (`--no-prefetch`: inline, before each step). The batches are the same either way.
    pub prefetch: bool,
    /// The burn backend the steps run on (`--backend`): the CPU, or a wgpu device in builds
    /// with the `wgpu` feature (the fast operations are CPU-only; on wgpu the composed ones
    /// run).
    pub backend: BurnBackend,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            data: PathBuf::from("data/sim"),
            source: DataSource::Sim,
            output: PathBuf::from("runs/multitask"),
            model: MultiGraspNetConfig::default(),
            task: Task::Multitask,
            pcgrad: true,
            gradient_balance: GradientBalance::Sum,
            selector_trains_backbone: false,
            selector_target: SelectorTarget::ObjectClass,
            init: None,
            losses: LossWeights::default(),
            augment: AugmentConfig::default(),
            seeds: SeedConfig::default(),
            steps: 1000,
            batch_size: 1,
            learning_rate: 5e-4,
            min_learning_rate: 0.0,
            seed: 0,
            frame_cache: 128,
            scene_cache: crate::data::DEFAULT_SCENE_CACHE.get(),
            checkpoint_every: 100,
            max_scenes: None,
            fast_ops: true,
            prefetch: true,
            backend: BurnBackend::Cpu,
        }
    }
}

fn invalid(field: &'static str, reason: impl Into<String>) -> TrainError {
    TrainError::Config { field, reason: reason.into() }
}

impl TrainConfig {
    /// How the backbone's sparse convolutions run.
    pub fn conv_ops(&self) -> BackboneOps {
        if self.fast_ops { BackboneOps::Fast } else { BackboneOps::Composed }
    }

    pub fn frame_cache_capacity(&self) -> Result<std::num::NonZeroUsize> {
        std::num::NonZeroUsize::new(self.frame_cache).ok_or_else(|| invalid("frame_cache", "keep at least one frame"))
    }

    pub fn scene_cache_capacity(&self) -> Result<std::num::NonZeroUsize> {
        std::num::NonZeroUsize::new(self.scene_cache).ok_or_else(|| invalid("scene_cache", "keep at least one scene"))
    }

    /// Reads a TOML file; missing keys take the defaults.
    pub fn from_toml_file(path: &std::path::Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
        let cfg: Self =
            toml::from_str(&text).map_err(|e| TrainError::Config { field: "config", reason: format!("{}: {e}", path.display()) })?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<()> {
        self.model.validate()?;
        self.frame_cache_capacity()?;
        self.scene_cache_capacity()?;
        if self.steps == 0 {
            return Err(invalid("steps", "must be at least 1"));
        }
        if self.batch_size == 0 {
            return Err(invalid("batch_size", "must be at least 1"));
        }
        if self.checkpoint_every == 0 {
            return Err(invalid("checkpoint_every", "must be at least 1"));
        }
        if self.seeds.num_seeds == 0 {
            return Err(invalid("seeds.num_seeds", "must be at least 1"));
        }
        if !(self.seeds.max_label_distance_m.is_finite() && self.seeds.max_label_distance_m > 0.0) {
            return Err(invalid("seeds.max_label_distance_m", "must be finite and positive"));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(invalid("learning_rate", "must be finite and positive"));
        }
        if !(self.min_learning_rate >= 0.0 && self.min_learning_rate <= self.learning_rate) {
            return Err(invalid("min_learning_rate", "must be in [0, learning_rate]"));
        }
        if !(0.0..=1.0).contains(&self.augment.flip_probability) {
            return Err(invalid("augment.flip_probability", "must be in [0, 1]"));
        }
        if !(self.augment.max_rotation_deg >= 0.0 && self.augment.max_rotation_deg <= 180.0) {
            return Err(invalid("augment.max_rotation_deg", "must be in [0, 180]"));
        }
        if let DataSource::Graspnet { scenes, views, .. } = &self.source {
            if scenes.is_empty() || *views == 0 {
                return Err(invalid("source", "graspnet needs scenes and views"));
            }
            if self.task != Task::Parallel {
                return Err(invalid("task", "GraspNet-1Billion has no vacuum labels: use task = \"parallel\""));
            }
            if self.selector_target == SelectorTarget::VisibleSeal {
                return Err(invalid("selector_target", "visible_seal reads vacuum labels, which GraspNet-1Billion has none of"));
            }
        }
        if self.task == Task::Selector && self.init.is_none() {
            return Err(invalid("init", "task = \"selector\" trains on a pretrained backbone: name its checkpoint"));
        }
        if self.max_scenes == Some(0) {
            return Err(invalid("max_scenes", "must be at least 1 when set"));
        }
        Ok(())
    }

    /// Learning rate at `step` (cosine decay, SPEC §4).
    pub fn learning_rate_at(&self, step: usize) -> f64 {
        let t = (step as f64 / self.steps as f64).clamp(0.0, 1.0);
        self.min_learning_rate + 0.5 * (self.learning_rate - self.min_learning_rate) * (1.0 + (std::f64::consts::PI * t).cos())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_shipped_config_reads_and_validates() {
        let dir = crate::test_support::manifest_dir().join("../../configs/train");
        let mut read = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                TrainConfig::from_toml_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                read += 1;
            }
        }
        assert!(read >= 5, "{read} configs in {}", dir.display());
    }

    #[test]
    fn cosine_schedule_ends() {
        let c = TrainConfig { steps: 100, learning_rate: 1e-3, min_learning_rate: 1e-5, ..TrainConfig::default() };
        assert!((c.learning_rate_at(0) - 1e-3).abs() < 1e-12);
        assert!((c.learning_rate_at(50) - (1e-5 + 0.5 * (1e-3 - 1e-5))).abs() < 1e-12);
        assert!((c.learning_rate_at(100) - 1e-5).abs() < 1e-12);
    }

    #[test]
    fn shipped_configs_parse_and_validate() {
        let dir = crate::test_support::manifest_dir().join("../../configs/train");
        let mut n = 0;
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "toml") {
                let c = TrainConfig::from_toml_file(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
                if p.ends_with("graspnet.toml") {
                    assert!(matches!(&c.source, DataSource::Graspnet { scenes, views: 256, .. } if scenes.len() == 100));
                }
                n += 1;
            }
        }
        assert!(n >= 3, "{n} configs in {}", dir.display());
    }

    #[test]
    fn toml_round_trip_and_validation() {
        let c = TrainConfig::default();
        let text = toml::to_string(&c).unwrap();
        let back: TrainConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, c);
        let bad = TrainConfig { steps: 0, ..TrainConfig::default() };
        assert!(matches!(bad.validate(), Err(TrainError::Config { field: "steps", .. })));
        let bad = TrainConfig { seeds: SeedConfig { max_label_distance_m: 0.0, ..SeedConfig::default() }, ..TrainConfig::default() };
        assert!(matches!(bad.validate(), Err(TrainError::Config { field: "seeds.max_label_distance_m", .. })));
        let bad = TrainConfig {
            source: DataSource::Graspnet { camera: "realsense".into(), scenes: vec![0], views: 1 },
            task: Task::Parallel,
            selector_target: SelectorTarget::VisibleSeal,
            ..TrainConfig::default()
        };
        assert!(matches!(bad.validate(), Err(TrainError::Config { field: "selector_target", .. })));
    }
}
