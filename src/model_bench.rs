//! `multigrasp model bench`: the network's forward on any cloud file, stage by stage with its
//! GFLOP/s against this machine's dense GEMM measured in the same run, and the served
//! pipeline's stages on the same cloud beside it, so that the server's `model` stage can be
//! reconciled with the forward and the network compared with other stacks on one cloud.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use multigrasp_geometry::Point;
use multigrasp_geometry::io::read_point_cloud;
use multigrasp_model::fast::{REFERENCE_GEMM, reference_gemm_gflops};
use multigrasp_model::geometry::PreparedBatch;
use multigrasp_model::pipeline::StageTimes;
use multigrasp_model::{InferenceEngine, ModelInput};

use crate::config::Config;
use crate::frame::{Frame, PlanOptions};
use crate::plan::EventSink;
use crate::planner::{BatchItem, ModelBackend, MultiGraspNetPlanner, MultiGraspNetPlannerConfig, Planner, crop_and_sample, load_engine};

#[derive(Args, Debug)]
pub struct ModelBenchArgs {
    #[command(flatten)]
    pub config: crate::cli::ServiceConfigArg,
    /// Cloud in the camera frame, metres: .ply, .pcd or .npy (N×3 float).
    #[arg(long)]
    pub input: PathBuf,
    /// Checkpoint (default: planner.multigraspnet.weights, else the embedded default model).
    #[arg(long, conflicts_with = "width")]
    pub weights: Option<PathBuf>,
    /// An untrained network of this width multiplier instead (1.0 = the paper's layer plan).
    #[arg(long)]
    pub width: Option<f32>,
    /// Frames per forward (copies of the cloud's sample).
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// Timed runs of each measurement; medians are printed.
    #[arg(long, default_value_t = 10)]
    pub iters: usize,
    /// Where the network runs (overrides planner.multigraspnet.backend; `wgpu` needs a build
    /// with `--features wgpu`).
    #[arg(long, value_enum)]
    pub backend: Option<ModelBackend>,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() { f64::NAN } else { v[v.len() / 2] }
}

/// The CPU this runs on, as the reports' machine lines name it.
fn machine() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = info.lines().find_map(|l| l.strip_prefix("model name")).and_then(|l| l.split(':').nth(1)).map_or("unknown CPU", str::trim);
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let avx512 = if info.split_whitespace().any(|f| f == "avx512f") { "yes" } else { "no" };
    format!("machine: {model}, {cores} cores, AVX-512 {avx512}")
}

/// The planner configuration the bench's network and the served pipeline share.
fn planner_config(config: &Config, args: &ModelBenchArgs) -> MultiGraspNetPlannerConfig {
    let mut c = config.planner.multigraspnet.clone();
    if let Some(w) = &args.weights {
        c.weights = Some(w.clone());
        c.random_init = false;
    }
    if let Some(width) = args.width {
        c.random_init = true;
        c.width_multiplier = width;
    }
    if let Some(b) = args.backend {
        c.backend = b;
    }
    c
}

/// What the tables of one run share: the engine, the run's size, the FLOP count per layer and
/// the dense GEMM rate measured in the same run.
struct BenchRun<'a> {
    engine: &'a InferenceEngine,
    iters: usize,
    batch: usize,
    flops: Vec<(String, u64)>,
    gemm_gflops: f64,
}

impl BenchRun<'_> {
    /// GFLOP per frame of the layers whose names start with `prefix`.
    fn gflop(&self, prefix: &str) -> f64 {
        self.flops.iter().filter(|(n, _)| n.starts_with(prefix)).map(|(_, f)| *f as f64 / 1e9).sum::<f64>()
    }

    /// The forward, stage by stage (medians; stage times summed over a batch's frames);
    /// returns the whole forward's median wall time, ms.
    fn forward_table(&self, points: &[Point]) -> Result<f64> {
        let (batch, gemm) = (self.batch, self.gemm_gflops);
        let inputs: Vec<ModelInput<'_>> = (0..batch).map(|_| ModelInput { points }).collect();
        self.engine.infer_batch_timed(&inputs)?; // warm-up: allocations, page faults
        let mut runs: Vec<StageTimes> = Vec::new();
        let mut walls = Vec::new();
        for _ in 0..self.iters {
            let t = Instant::now();
            runs.push(self.engine.infer_batch_timed(&inputs)?.1);
            walls.push(t.elapsed().as_secs_f64() * 1e3);
        }
        let med = |f: fn(&StageTimes) -> f64| median(runs.iter().map(f).collect());
        let rate = |gf: f64, ms: f64| if ms > 0.0 { batch as f64 * gf / (ms / 1e3) } else { f64::NAN };
        println!("Forward (`InferenceEngine::infer_batch`, what the server's `model` stage times):");
        println!("| stage | median ms | GFLOP per frame | GFLOP/s (% GEMM) |");
        println!("|---|---|---|---|");
        let rows: [(&str, f64, Option<f64>); 8] = [
            ("prepare (voxels, kernel maps)", med(|t| t.prepare_ms), None),
            ("backbone", med(|t| t.backbone_ms), Some(self.gflop("backbone"))),
            ("heads", med(|t| t.heads_ms), None),
            ("sampling", med(|t| t.sampling_ms), None),
            ("approach", med(|t| t.approach_ms), None),
            ("grouping", med(|t| t.grouping_ms), None),
            ("crop + swad", med(|t| t.crop_swad_ms), Some(self.gflop("parallel_refiner"))),
            ("vacuum", med(|t| t.vacuum_ms), None),
        ];
        for (name, ms, gf) in rows {
            match gf {
                Some(gf) => {
                    let r = rate(gf, ms);
                    println!("| {name} | {ms:.1} | {gf:.3} | {r:.1} ({:.0} %) |", 100.0 * r / gemm);
                }
                None => println!("| {name} | {ms:.1} | | |"),
            }
        }
        let forward_ms = median(walls);
        println!("| **whole forward (wall)** | **{forward_ms:.1}** | {:.3} | |", self.gflop(""));
        println!();
        Ok(forward_ms)
    }

    /// The backbone's stages at batch 1.
    fn backbone_table(&self, sampled: &[[f32; 3]]) -> Result<()> {
        let prepared = PreparedBatch::new(&[sampled], self.engine.config().voxel_size_m)?;
        let net = self.engine.fast_net();
        let profiles: Vec<Vec<(String, f64)>> = (0..self.iters).map(|_| net.backbone_forward_profiled(&prepared.geometry).1).collect();
        println!("Backbone stages, batch 1:");
        println!("| stage | median ms | GFLOP | GFLOP/s (% GEMM) |");
        println!("|---|---|---|---|");
        if let Some(first) = profiles.first() {
            for (i, (name, _)) in first.iter().enumerate() {
                let ms = median(profiles.iter().filter_map(|p| p.get(i).map(|s| s.1)).collect());
                let gf = self.gflop(&format!("backbone.{name}"));
                let r = if ms > 0.0 { gf / (ms / 1e3) } else { f64::NAN };
                println!("| {name} | {ms:.2} | {gf:.3} | {r:.1} ({:.0} %) |", 100.0 * r / self.gemm_gflops);
            }
        }
        println!();
        Ok(())
    }
}

/// The served pipeline on the same cloud: one frame per plan, as one stream sends them;
/// returns the `model` stage's median, ms.
fn served_table(planner: &mut MultiGraspNetPlanner, frame: &Frame, iters: usize) -> Result<f64> {
    let events = EventSink::disabled();
    let mut stage_runs: Vec<Vec<(&'static str, f64)>> = Vec::new();
    for i in 0..=iters {
        let outcome = planner
            .plan_batch(&[BatchItem { frame, events: &events }])
            .pop()
            .context("the planner answered no frame")?
            .with_context(|| format!("planning {}", frame.frame_id))?;
        if i > 0 {
            let mut stages: Vec<(&'static str, f64)> = outcome.timings.stages.iter().map(|(s, d)| (*s, d.as_secs_f64() * 1e3)).collect();
            stages.push(("total", outcome.timings.total().as_secs_f64() * 1e3));
            stage_runs.push(stages);
        }
    }
    println!("Served pipeline (`multigrasp serve`'s planner, one frame per plan; stages as PlanSummary reports them):");
    println!("| stage | median ms |");
    println!("|---|---|");
    let mut served_model = f64::NAN;
    if let Some(first) = stage_runs.first() {
        for (name, _) in first {
            let ms = median(stage_runs.iter().filter_map(|r| r.iter().find(|(s, _)| s == name).map(|(_, v)| *v)).collect());
            if *name == "model" {
                served_model = ms;
            }
            println!("| {name} | {ms:.1} |");
        }
    }
    Ok(served_model)
}

pub fn run(args: ModelBenchArgs) -> Result<()> {
    let config = args.config.load()?;
    let iters = args.iters.max(1);
    let batch = args.batch.max(1);
    let planner_cfg = planner_config(&config, &args);
    let engine: InferenceEngine = load_engine(&planner_cfg).context("loading the model")?;
    let cloud = read_point_cloud(&args.input).with_context(|| format!("reading {}", args.input.display()))?;
    let frame = Frame::from_file_cloud(args.input.display().to_string(), cloud, PlanOptions::with_defaults(10));
    // The points the server would give the network for this cloud.
    let sampled = crop_and_sample(&frame, engine.config().num_points, config.limits.min_points as usize, planner_cfg.sample_seed)
        .context("sampling the cloud as the server does")?;
    let gemm_gflops = reference_gemm_gflops();
    let (voxels, flops) = engine.flops_report(&sampled)?;
    println!("{}", machine());
    println!(
        "model: width {} · backend {:?} · {} parameters · weights {} · cloud {} ({} points, {} sampled, {voxels} voxels) · batch {batch} · {iters} runs · {} rayon threads",
        engine.config().backbone.width_multiplier,
        planner_cfg.backend,
        engine.parameter_count(),
        &engine.weights_sha256()[..12],
        frame.frame_id,
        frame.points.len(),
        sampled.len(),
        rayon::current_num_threads()
    );
    let (m, k, n) = REFERENCE_GEMM;
    println!("dense GEMM {m}x{k}x{n}, same run: {gemm_gflops:.1} GFLOP/s");
    println!();
    let bench = BenchRun { engine: &engine, iters, batch, flops, gemm_gflops };
    let forward_ms = bench.forward_table(&sampled)?;
    // The per-stage profile is the fast path's; on a burn backend the forward table stands alone.
    if planner_cfg.backend == ModelBackend::Fast {
        bench.backbone_table(&sampled)?;
    }
    let mut planner = MultiGraspNetPlanner::new(planner_cfg, config.limits.min_points as usize).context("loading the planner")?;
    let served_model = served_table(&mut planner, &frame, iters)?;
    if batch == 1 {
        println!();
        println!(
            "served `model` stage / forward: {:.2}× ({served_model:.1} ms against {forward_ms:.1} ms on the same sample)",
            served_model / forward_ms
        );
    }
    Ok(())
}
