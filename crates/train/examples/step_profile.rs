//! Where a training step's time goes: runs the trainer for `--steps` steps into a scratch
//! directory and prints the mean of each phase of the step log's `profile` (after
//! `--warmup` steps) as the Markdown table of `crates/train/BENCHMARKS.md`.
//!
//! `cargo run --release -p multigrasp-train --example step_profile -- --config
//! configs/train/default.toml --data data/sim-10 --steps 23 --warmup 3` (the other
//! `multigrasp train` flags apply too).

use std::io::BufRead;

use clap::Parser;
use multigrasp_train::{RunOptions, train};

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: multigrasp_train::cli::TrainArgs,
    /// Steps left out of the means (allocator and cache warm-up).
    #[arg(long, default_value_t = 3)]
    warmup: usize,
}

/// The phases of `StepProfile`, in the order a step runs them.
const PHASES: [(&str, &str); 8] = [
    ("data", "data: frames, sampling, augmentation, targets"),
    ("voxelize", "voxels and kernel maps"),
    ("wait", "waiting for the prefetched batch"),
    ("backbone_forward", "backbone forward"),
    ("heads", "heads: forward, losses, backward to the features"),
    ("backbone_backward", "backbone backward"),
    ("optimizer", "gradient merge and Adam"),
    ("wall", "**step (wall)**"),
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cli = Cli::parse();
    let mut cfg = cli.args.config()?;
    let scratch = tempfile::tempdir()?;
    if cli.args.output.is_none() {
        cfg.output = scratch.path().to_path_buf();
    }
    let steps = cli.args.steps.unwrap_or(cfg.steps).min(cfg.steps);
    if steps <= cli.warmup {
        return Err(format!("--steps ({steps}) must exceed --warmup ({})", cli.warmup).into());
    }
    let opts = RunOptions { resume: false, progress: !cli.args.quiet, command: "step_profile".into(), stop_after: Some(steps) };
    train(&cfg, &opts)?;

    let log = std::fs::File::open(cfg.output.join(multigrasp_train::trainer::LOG_FILE))?;
    let mut sums = [0.0f64; PHASES.len()];
    let mut counted = 0usize;
    for line in std::io::BufReader::new(log).lines() {
        let v: serde_json::Value = serde_json::from_str(&line?)?;
        if v["step"].as_u64().is_some_and(|s| (s as usize) < cli.warmup) {
            continue;
        }
        for (sum, (key, _)) in sums.iter_mut().zip(PHASES) {
            *sum += v["profile"][key].as_f64().ok_or_else(|| format!("log line without profile.{key}"))?;
        }
        counted += 1;
    }
    let mean = |i: usize| sums[i] / counted as f64;
    let wall = mean(PHASES.len() - 1);
    println!(
        "{} threads, {} steps of batch {} ({} points, width ×{}, fast ops {}, prefetch {}), mean of the last {counted}\n",
        rayon::current_num_threads(),
        steps,
        cfg.batch_size,
        cfg.model.num_points,
        cfg.model.backbone.width_multiplier,
        if cfg.fast_ops { "on" } else { "off" },
        if cfg.prefetch { "on" } else { "off" },
    );
    println!("| phase | ms / step | share of the step |");
    println!("|---|---:|---:|");
    for (i, (key, label)) in PHASES.iter().enumerate() {
        let ms = 1e3 * mean(i);
        let share = if *key == "wall" {
            String::new()
        } else if cfg.prefetch && matches!(*key, "data" | "voxelize") {
            "(prefetch thread)".to_string()
        } else {
            format!("{:.0} %", 100.0 * mean(i) / wall)
        };
        println!("| {label} | {ms:.1} | {share} |");
    }
    println!("\n{:.2} frames / s", cfg.batch_size as f64 / wall);
    Ok(())
}
