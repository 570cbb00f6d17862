//! Latency of MultiGraspNet on a 20 000-point table-top frame at batch 1, 2 and 4, per stage,
//! with the achieved GFLOP/s of the sparse backbone against a dense GEMM measured in the same
//! run, and the burn backbone (flex; ndarray with `--features ndarray`) for comparison with
//! the fast path.
//!
//! `cargo bench -p multigrasp-model --bench forward` (env `MG_BENCH_WIDTH` = width multiplier,
//! default 1.0; env `MG_BENCH_WEIGHTS` = a checkpoint, e.g. the shipped
//! `models/multigraspnet-default.safetensors`, whose configuration then sets the network and
//! the points per frame, as the server samples them).

use std::time::Instant;

use burn::tensor::Device;
use criterion::{BenchmarkId, Criterion, Throughput};
use multigrasp_model::fast::{ConvStrategy, FoldedConv, REFERENCE_GEMM, reference_gemm_gflops};
use multigrasp_model::geometry::PreparedBatch;
use multigrasp_model::mat::Mat;
use multigrasp_model::scene::table_top_scene;
use multigrasp_model::{BatchSchedule, ComputePath, InferenceEngine, ModelInput, MultiGraspNet, MultiGraspNetConfig};

/// Points per frame of the full configuration (the 20 000-point frame).
const FULL_POINTS: usize = 20_000;
const BATCHES: [usize; 3] = [1, 2, 4];
const GEMM_M: usize = REFERENCE_GEMM.0;
const GEMM_K: usize = REFERENCE_GEMM.1;
const GEMM_N: usize = REFERENCE_GEMM.2;
const STAGE_RUNS: usize = 5;

fn width() -> f32 {
    std::env::var("MG_BENCH_WIDTH").ok().and_then(|v| v.parse().ok()).unwrap_or(1.0)
}

fn engine() -> InferenceEngine {
    match std::env::var_os("MG_BENCH_WEIGHTS") {
        Some(path) => InferenceEngine::from_checkpoint(std::path::Path::new(&path), ComputePath::Fast).expect("checkpoint"),
        None => InferenceEngine::random(MultiGraspNetConfig::small(width()), 1, ComputePath::Fast).expect("engine"),
    }
}

/// Points per frame, set once in `main`: the checkpoint's own count when one is given, else
/// [`FULL_POINTS`].
static POINTS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();

fn points() -> usize {
    *POINTS.get().unwrap_or(&FULL_POINTS)
}

fn frames(n: usize) -> Vec<Vec<[f32; 3]>> {
    (0..n).map(|i| table_top_scene(points(), 100 + i as u64)).collect()
}

/// CPU time (user + system) of this process so far, seconds, from `/proc/self/stat`
/// (Linux; `None` elsewhere). On a shared machine, CPU time per frame is the contention-free
/// cost: wall time also counts the time other processes hold the cores.
fn process_cpu_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / CLOCK_TICKS_PER_S)
}
/// Linux USER_HZ.
const CLOCK_TICKS_PER_S: f64 = 100.0;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Per-stage medians, printed as a table for BENCHMARKS.md.
fn stage_report(engine: &mut InferenceEngine) {
    let peak = reference_gemm_gflops();
    let frame = table_top_scene(points(), 100);
    let (voxels, flops) = engine.flops_report(&frame).expect("flops");
    let backbone_flops: u64 = flops.iter().filter(|(n, _)| n.starts_with("backbone")).map(|(_, f)| f).sum();
    let refiner_flops: u64 = flops.iter().filter(|(n, _)| n == "parallel_refiner").map(|(_, f)| f).sum();
    println!(
        "model: width {} · {} parameters · {} points · {} voxels · backbone {:.2} GFLOP · refiner {:.2} GFLOP · GEMM {}x{}x{} {:.1} GFLOP/s · {} rayon threads",
        engine.config().backbone.width_multiplier,
        engine.parameter_count(),
        points(),
        voxels,
        backbone_flops as f64 / 1e9,
        refiner_flops as f64 / 1e9,
        GEMM_M,
        GEMM_K,
        GEMM_N,
        peak,
        rayon::current_num_threads()
    );
    for (name, f) in &flops {
        println!("  flops {name}: {:.3} GFLOP", *f as f64 / 1e9);
    }
    println!(
        "Stage times are medians of {STAGE_RUNS} runs, summed over the frames of a batch (CPU time per stage); wall = elapsed time of the whole call."
    );
    println!(
        "| schedule | batch | prepare | backbone | heads | sampling | approach | grouping | crop+swad | vacuum | wall ms | wall ms/frame | frames/s | CPU ms/frame | backbone GFLOP/s (% GEMM) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for schedule in [BatchSchedule::Joint, BatchSchedule::FrameParallel] {
        engine.set_schedule(schedule);
        for &b in &BATCHES {
            if b == 1 && schedule == BatchSchedule::FrameParallel {
                continue; // a batch of one always runs jointly
            }
            let fr = frames(b);
            let inputs: Vec<ModelInput> = fr.iter().map(|f| ModelInput { points: f }).collect();
            let mut runs = Vec::new();
            let mut walls = Vec::new();
            let cpu0 = process_cpu_s();
            for _ in 0..STAGE_RUNS {
                let t = Instant::now();
                runs.push(engine.infer_batch_timed(&inputs).expect("forward").1);
                walls.push(t.elapsed().as_secs_f64() * 1e3);
            }
            let m = |f: &dyn Fn(&multigrasp_model::pipeline::StageTimes) -> f64| median(runs.iter().map(f).collect());
            let cpu_ms_per_frame = match (cpu0, process_cpu_s()) {
                (Some(a), Some(z)) => 1e3 * (z - a) / (STAGE_RUNS * b) as f64,
                _ => f64::NAN,
            };
            let backbone = m(&|t| t.backbone_ms);
            let wall = median(walls);
            // Joint: the backbone time is wall time on all threads; frame-parallel: CPU time
            // summed over workers, so divide by the cores in use for a per-core rate.
            let cores = if schedule == BatchSchedule::Joint { 1.0 } else { (b.min(rayon::current_num_threads())) as f64 };
            let gflops = b as f64 * backbone_flops as f64 / (backbone / 1e3) / 1e9 * cores;
            println!(
                "| {schedule:?} | {b} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.2} | {:.0} | {:.1} ({:.0} %) |",
                m(&|t| t.prepare_ms),
                backbone,
                m(&|t| t.heads_ms),
                m(&|t| t.sampling_ms),
                m(&|t| t.approach_ms),
                m(&|t| t.grouping_ms),
                m(&|t| t.crop_swad_ms),
                m(&|t| t.vacuum_ms),
                wall,
                wall / b as f64,
                1e3 * b as f64 / wall,
                cpu_ms_per_frame,
                gflops,
                100.0 * gflops / peak
            );
        }
    }
    engine.set_schedule(BatchSchedule::FrameParallel);
    // The same batch-1 forward on one thread: the scaling of the two-thread figures above.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    let fr = frames(1);
    let inputs: Vec<ModelInput> = fr.iter().map(|f| ModelInput { points: f }).collect();
    let cpu0 = process_cpu_s();
    let single: Vec<multigrasp_model::pipeline::StageTimes> =
        (0..STAGE_RUNS).map(|_| pool.install(|| engine.infer_batch_timed(&inputs).expect("forward").1)).collect();
    let cpu = match (cpu0, process_cpu_s()) {
        (Some(a), Some(z)) => 1e3 * (z - a) / STAGE_RUNS as f64,
        _ => f64::NAN,
    };
    println!(
        "1 thread, batch 1: CPU {cpu:.0} ms/frame; wall: backbone {:.1} ms ({:.1} GFLOP/s), crop+swad {:.1} ms, total {:.1} ms",
        median(single.iter().map(|t| t.backbone_ms).collect()),
        backbone_flops as f64 / (median(single.iter().map(|t| t.backbone_ms).collect()) / 1e3) / 1e9,
        median(single.iter().map(|t| t.crop_swad_ms).collect()),
        median(single.iter().map(|t| t.total_ms()).collect())
    );
    let batch = PreparedBatch::new(&[&frame], engine.config().voxel_size_m).expect("prepare");
    backbone_stages(engine, &batch, &flops, &pool);
    // The burn module's backbone on burn's CPU backends, same frame (the trainable path);
    // `--features ndarray` adds the ndarray backend.
    #[allow(unused_mut)]
    let mut devices = vec![("flex", Device::flex())];
    #[cfg(feature = "ndarray")]
    devices.push(("ndarray", Device::ndarray()));
    for (name, device) in devices {
        let model = MultiGraspNet::from_state(engine.config(), engine.state_dict(), &device).expect("model");
        let mut t_burn = Vec::new();
        for _ in 0..3 {
            let t = Instant::now();
            let f = model.backbone_forward(&batch, &device);
            let _ = f.into_data();
            t_burn.push(t.elapsed().as_secs_f64() * 1e3);
        }
        println!("burn {name} backbone (batch 1): {:.1} ms", median(t_burn));
    }
}

/// Where the backbone's time goes at batch 1: each stage's median wall time and rate on one
/// thread and on all threads, with the single-thread GEMM rate of the same run as the floor.
fn backbone_stages(engine: &InferenceEngine, batch: &PreparedBatch, flops: &[(String, u64)], single: &rayon::ThreadPool) {
    let net = engine.fast_net();
    let stage_medians = || -> Vec<(String, f64)> {
        let runs: Vec<Vec<(String, f64)>> = (0..STAGE_RUNS).map(|_| net.backbone_forward_profiled(&batch.geometry).1).collect();
        runs[0].iter().enumerate().map(|(i, (name, _))| (name.clone(), median(runs.iter().map(|r| r[i].1).collect()))).collect()
    };
    let one = single.install(stage_medians);
    let all = stage_medians();
    let gemm_one = single.install(reference_gemm_gflops);
    println!("Backbone stages, batch 1 (medians of {STAGE_RUNS}; GEMM {GEMM_M}x{GEMM_K}x{GEMM_N} on 1 thread: {gemm_one:.1} GFLOP/s):");
    println!("| stage | GFLOP | 1 thread ms | 1 thread GFLOP/s (% GEMM) | {} threads ms | speed-up |", rayon::current_num_threads());
    println!("|---|---|---|---|---|---|");
    for ((name, t1), (_, tn)) in one.iter().zip(&all) {
        let gflop = flops.iter().find(|(n, _)| n == &format!("backbone.{name}")).map_or(0.0, |(_, f)| *f as f64 / 1e9);
        let rate = gflop / (t1 / 1e3);
        println!("| {name} | {gflop:.3} | {t1:.1} | {rate:.1} ({:.0} %) | {tn:.1} | {:.2}× |", 100.0 * rate / gemm_one, t1 / tn);
    }
}

/// One block8-shaped convolution (224 → 192, kernel 3, level 0 of the frame) under both
/// thread strategies, throughput in FLOP.
fn conv_strategies(c: &mut Criterion) {
    let frame: Vec<[f32; 3]> = table_top_scene(points(), 100);
    let batch = PreparedBatch::new(&[&frame], 0.005).expect("prepare");
    let map = &batch.geometry.sub[0];
    let (cin, cout) = (224, 192);
    let conv = FoldedConv {
        volume: 27,
        cin,
        cout,
        weight: (0..27 * cin * cout).map(|i| ((i % 17) as f32 - 8.0) * 1e-3).collect(),
        bias: vec![0.0; cout],
    };
    let x = Mat::from_vec(map.num_in(), cin, (0..map.num_in() * cin).map(|i| (i % 13) as f32 * 0.1).collect());
    let mut group = c.benchmark_group("sparse_conv_224x192_k3");
    group.throughput(Throughput::Elements(2 * conv.macs(map)));
    for (name, s) in [("row_parallel", ConvStrategy::RowParallel), ("offset_parallel", ConvStrategy::OffsetParallel)] {
        group.bench_function(name, |b| b.iter(|| conv.sparse_forward_with(&x, map, s)));
    }
    group.finish();
}

fn main() {
    let mut engine = engine();
    if std::env::var_os("MG_BENCH_WEIGHTS").is_some() {
        let _ = POINTS.set(engine.config().num_points);
    }
    stage_report(&mut engine);
    let mut c = Criterion::default().sample_size(10).configure_from_args();
    conv_strategies(&mut c);
    let mut group = c.benchmark_group("forward_20k");
    group.measurement_time(std::time::Duration::from_secs(8));
    for &b in &BATCHES {
        let fr = frames(b);
        let inputs: Vec<ModelInput> = fr.iter().map(|f| ModelInput { points: f }).collect();
        group.throughput(Throughput::Elements(b as u64));
        group.bench_with_input(BenchmarkId::from_parameter(b), &inputs, |bench, inputs| {
            bench.iter(|| engine.infer_batch(inputs).expect("forward"))
        });
    }
    group.finish();
    c.final_summary();
}
