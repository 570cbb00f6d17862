//! Where a training step's time goes: runs the trainer for `--steps` steps into a scratch
//! directory and prints the mean of each phase of the step log's `profile` (after
//! `--warmup` steps) as the Markdown table of `crates/train/BENCHMARKS.md`; with
//! `--compare-reference`, then the same steps on the reference path (burn's composed
//! operations, batches drawn inline: `--no-fast-ops --no-prefetch`) and the ratio of the two.
//!
//! `cargo run --release -p multigrasp-train --example step_profile -- --config
//! configs/train/default.toml --data data/sim-train40 --steps 60 --warmup 10
//! --compare-reference` (the other `multigrasp train` flags apply too).

use std::io::BufRead;

use clap::Parser;
use multigrasp_train::{RunOptions, TrainConfig, train};

// The allocator of the `multigrasp` binary, whose `train` this times, with its options
// (src/main.rs says why `thp:always`).
#[cfg(all(unix, not(target_env = "musl")))]
#[global_allocator]
static ALLOCATOR: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;
#[cfg(all(unix, not(target_env = "musl")))]
#[unsafe(export_name = "_rjem_malloc_conf")]
static MALLOC_CONF: &u8 = &b"thp:always\0"[0];

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: multigrasp_train::cli::TrainArgs,
    /// Steps left out of the means (allocator and cache warm-up).
    #[arg(long, default_value_t = 3)]
    warmup: usize,
    /// Also run the reference path and print the speed-up.
    #[arg(long)]
    compare_reference: bool,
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

/// What a profiled run measured.
struct Profile {
    /// Mean seconds of each phase after the warm-up.
    means: [f64; PHASES.len()],
    /// The weighted total loss of every step.
    totals: Vec<f64>,
}

/// Runs `steps` steps of `cfg` in a scratch directory.
fn profile(cfg: &TrainConfig, steps: usize, warmup: usize, progress: bool) -> Result<Profile, Box<dyn std::error::Error>> {
    let scratch = tempfile::tempdir()?;
    let cfg = TrainConfig { output: scratch.path().to_path_buf(), ..cfg.clone() };
    let opts = RunOptions { resume: false, progress, command: "step_profile".into(), stop_after: Some(steps) };
    train(&cfg, &opts)?;
    let log = std::fs::File::open(cfg.output.join(multigrasp_train::trainer::LOG_FILE))?;
    let mut sums = [0.0f64; PHASES.len()];
    let mut counted = 0usize;
    let mut totals = Vec::new();
    for line in std::io::BufReader::new(log).lines() {
        let v: serde_json::Value = serde_json::from_str(&line?)?;
        totals.push(v["total"].as_f64().ok_or("log line without total")?);
        if v["step"].as_u64().is_some_and(|s| (s as usize) < warmup) {
            continue;
        }
        for (sum, (key, _)) in sums.iter_mut().zip(PHASES) {
            *sum += v["profile"][key].as_f64().ok_or_else(|| format!("log line without profile.{key}"))?;
        }
        counted += 1;
    }
    Ok(Profile { means: sums.map(|s| s / counted.max(1) as f64), totals })
}

fn print_table(cfg: &TrainConfig, steps: usize, warmup: usize, means: &[f64; PHASES.len()]) {
    let wall = means[PHASES.len() - 1];
    println!(
        "{} threads, {steps} steps of batch {} ({} points, width ×{}, fast ops {}, prefetch {}), mean of steps {warmup}..{steps}\n",
        rayon::current_num_threads(),
        cfg.batch_size,
        cfg.model.num_points,
        cfg.model.backbone.width_multiplier,
        if cfg.fast_ops { "on" } else { "off" },
        if cfg.prefetch { "on" } else { "off" },
    );
    println!("| phase | ms / step | share of the step |");
    println!("|---|---:|---:|");
    for ((key, label), mean) in PHASES.iter().zip(means) {
        let share = if *key == "wall" {
            String::new()
        } else if cfg.prefetch && matches!(*key, "data" | "voxelize") {
            "(prefetch thread)".to_string()
        } else {
            format!("{:.0} %", 100.0 * mean / wall)
        };
        println!("| {label} | {:.1} | {share} |", 1e3 * mean);
    }
    println!("\n{:.2} frames / s\n", cfg.batch_size as f64 / wall);
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cli = Cli::parse();
    let cfg = cli.args.config()?;
    let steps = cli.args.steps.unwrap_or(cfg.steps).min(cfg.steps);
    if steps <= cli.warmup {
        return Err(format!("--steps ({steps}) must exceed --warmup ({})", cli.warmup).into());
    }
    let run = profile(&cfg, steps, cli.warmup, !cli.args.quiet)?;
    print_table(&cfg, steps, cli.warmup, &run.means);
    if cli.compare_reference {
        let reference_cfg = TrainConfig { fast_ops: false, prefetch: false, ..cfg.clone() };
        let reference = profile(&reference_cfg, steps, cli.warmup, !cli.args.quiet)?;
        print_table(&reference_cfg, steps, cli.warmup, &reference.means);
        let wall = PHASES.len() - 1;
        println!("speed-up, frames / s: {:.2}×", reference.means[wall] / run.means[wall]);
        // The two loss curves, step by step.
        let relative: Vec<f64> = run.totals.iter().zip(&reference.totals).map(|(a, b)| (a - b).abs() / b.abs()).collect();
        let max = relative.iter().copied().fold(0.0f64, f64::max);
        let mean = relative.iter().sum::<f64>() / relative.len().max(1) as f64;
        let (last_new, last_ref) = (run.totals.last().copied().unwrap_or(f64::NAN), reference.totals.last().copied().unwrap_or(f64::NAN));
        println!(
            "loss curves over {} steps: relative difference per step mean {mean:.2e}, max {max:.2e}; first step {:.2e}; last step {last_new:.4} vs {last_ref:.4}",
            relative.len(),
            relative.first().copied().unwrap_or(f64::NAN)
        );
    }
    Ok(())
}
