//! `multigrasp train`: clap arguments over [`TrainConfig`] (mounted by the main binary).

use std::path::PathBuf;

use clap::{Args, ValueEnum};

use multigrasp_model::BurnBackend;

use crate::config::{Task, TrainConfig};
use crate::error::Result;
use crate::trainer::{RunOptions, train};

/// The burn backend of `--backend`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BackendArg {
    /// burn's CPU backend (with the fast operations).
    Cpu,
    /// wgpu's default adapter (builds with the `wgpu` feature).
    Wgpu,
}

impl From<BackendArg> for BurnBackend {
    fn from(b: BackendArg) -> Self {
        match b {
            BackendArg::Cpu => BurnBackend::Cpu,
            BackendArg::Wgpu => BurnBackend::Wgpu,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum TaskArg {
    Multitask,
    Parallel,
    Vacuum,
    Selector,
}

impl From<TaskArg> for Task {
    fn from(t: TaskArg) -> Self {
        match t {
            TaskArg::Multitask => Task::Multitask,
            TaskArg::Parallel => Task::Parallel,
            TaskArg::Vacuum => Task::Vacuum,
            TaskArg::Selector => Task::Selector,
        }
    }
}

/// Train MultiGraspNet on a simulated dataset (flags override the config file).
#[derive(Args, Debug, Clone)]
pub struct TrainArgs {
    /// TOML training configuration (see `configs/train/`); defaults when omitted.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Dataset root (`multigrasp dataset generate --out …`).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Output directory for checkpoints and the loss log.
    #[arg(long)]
    pub output: Option<PathBuf>,
    #[arg(long, value_enum)]
    pub task: Option<TaskArg>,
    /// Turn PCGrad off (the "multitask without PCGrad" variant).
    #[arg(long)]
    pub no_pcgrad: bool,
    /// Start from this checkpoint (`--task selector` fine-tunes its gripper selector).
    #[arg(long)]
    pub init: Option<PathBuf>,
    #[arg(long)]
    pub steps: Option<usize>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// Use only the first N training scenes (small-data table).
    #[arg(long)]
    pub max_scenes: Option<usize>,
    /// What the gripper selector learns to say on an object (config `selector_target`).
    #[arg(long, value_enum)]
    pub selector_target: Option<crate::config::SelectorTarget>,
    /// Continue from `<output>/resume/` if a previous run of the same config stopped.
    #[arg(long)]
    pub resume: bool,
    /// Stop after this many steps of this invocation (resume later with `--resume`).
    #[arg(long)]
    pub stop_after: Option<usize>,
    /// Compose the sparse convolutions from burn's operations (the reference) instead of the
    /// fast CPU operation with its hand-written backward.
    #[arg(long)]
    pub no_fast_ops: bool,
    /// Draw each batch inline before its step instead of in a prefetch thread.
    #[arg(long)]
    pub no_prefetch: bool,
    /// The burn backend the steps run on (overrides `backend`).
    #[arg(long, value_enum)]
    pub backend: Option<BackendArg>,
    /// No progress bar (logs still go to `<output>/train_log.jsonl`).
    #[arg(long)]
    pub quiet: bool,
}

impl TrainArgs {
    /// The effective configuration.
    pub fn config(&self) -> Result<TrainConfig> {
        let mut cfg = match &self.config {
            Some(p) => TrainConfig::from_toml_file(p)?,
            None => TrainConfig::default(),
        };
        if let Some(d) = &self.data {
            cfg.data = d.clone();
        }
        if let Some(o) = &self.output {
            cfg.output = o.clone();
        }
        if let Some(t) = self.task {
            cfg.task = t.into();
        }
        if self.no_pcgrad {
            cfg.pcgrad = false;
        }
        if let Some(i) = &self.init {
            cfg.init = Some(i.clone());
        }
        if let Some(s) = self.steps {
            cfg.steps = s;
        }
        if let Some(s) = self.seed {
            cfg.seed = s;
        }
        if self.max_scenes.is_some() {
            cfg.max_scenes = self.max_scenes;
        }
        if let Some(t) = self.selector_target {
            cfg.selector_target = t;
        }
        if self.no_fast_ops {
            cfg.fast_ops = false;
        }
        if self.no_prefetch {
            cfg.prefetch = false;
        }
        if let Some(b) = self.backend {
            cfg.backend = b.into();
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

/// Runs `multigrasp train`.
pub fn run_train(args: &TrainArgs) -> Result<()> {
    let cfg = args.config()?;
    let command = format!("config {}", args.config.as_ref().map_or_else(|| "(defaults)".to_string(), |p| p.display().to_string()));
    let report = train(&cfg, &RunOptions { resume: args.resume, progress: !args.quiet, command, stop_after: args.stop_after })?;
    let first = report.first.map_or(f32::NAN, |l| l.total);
    println!(
        "trained {} steps on {} frames in {:.0} s; loss {:.4} → {:.4}; weights {}",
        report.steps,
        report.frames,
        report.wall_s,
        first,
        report.last.total,
        report.weights.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;
    use crate::config::SelectorTarget;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        train: TrainArgs,
    }

    #[test]
    fn flags_override_the_config() {
        let config = crate::test_support::manifest_dir().join("../../configs/train/default.toml");
        let cli = Cli::try_parse_from([
            "train",
            "--config",
            config.to_str().unwrap(),
            "--selector-target",
            "visible-seal",
            "--max-scenes",
            "3",
            "--no-pcgrad",
        ])
        .unwrap();
        let cfg = cli.train.config().unwrap();
        assert_eq!(cfg.selector_target, SelectorTarget::VisibleSeal);
        assert_eq!(cfg.max_scenes, Some(3));
        assert!(!cfg.pcgrad);
        // Without the flag the file's (here the default) target stands.
        let cli = Cli::try_parse_from(["train"]).unwrap();
        assert_eq!(cli.train.config().unwrap().selector_target, SelectorTarget::ObjectClass);
    }
}
