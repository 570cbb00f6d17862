//! What a post-processing check costs a frame: the embedded default model plans simulated
//! cell frames (the cell's camera over 6-object test_seen / 5-object test_novel scenes) with
//! the default configuration and with one check changed, alternating, in the same run.
//! Prints the median post-processing stage of that check's gripper and the median whole
//! plan of each, and their ratio; and the check's cost with per frame the fastest round,
//! the figure least moved by other work on a shared machine.
//!
//! `--check seal` (default): the cup seal fit (`postprocess::seal`) on against off.
//! `--check collision`: the parallel collision check against the whole input cloud (the
//! default) against only the model's sampled points (`collision.cloud = "sampled"`).
//! `--check safety`: the support and free-space checks (`postprocess::support`,
//! `postprocess::safety`: stages `support`, `seed_patches` and `free_space`) on against both off.
//! `--points N`: render at 1280×720 and keep N points of each frame (evenly strided).
//!
//! cargo bench -p multigrasp --bench postprocess_checks [-- --check seal|collision|safety --frames N --repeats N --points N]

use std::time::{Duration, Instant};

use multigrasp::config::Config;
use multigrasp::frame::{Frame, PlanOptions, SwitchingPolicy};
use multigrasp::plan::EventSink;
use multigrasp::planner::{BatchItem, build_planner};
use multigrasp::postprocess::CollisionCloud;
use multigrasp_geometry::depth::{DepthConfig, Intrinsics, depth_to_cloud};
use multigrasp_geometry::nalgebra::Point3;
use multigrasp_sim::camera::{CameraKind, CameraNoiseModel, look_at, render};
use multigrasp_sim::objects::ObjectLibrary;
use multigrasp_sim::scene::{Scene, SceneConfig, SceneSplit};

/// The cell's camera (`CellLayout::default()` in `clients/`): 70 cm over the table centre.
const CAMERA_EYE: [f32; 3] = [0.05, 0.0, 0.70];

fn arg_str(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned()
}

fn arg(name: &str, default: usize) -> usize {
    arg_str(name).and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn frames(n: usize, points_wanted: Option<usize>) -> Vec<Frame> {
    let camera = if points_wanted.is_some() { CameraKind::Realsense1280x720 } else { CameraKind::Realsense640x360 };
    let library = ObjectLibrary::standard().expect("object library");
    let pose = look_at(&Point3::from(CAMERA_EYE), &Point3::origin(), std::f32::consts::PI);
    (0..n)
        .map(|k| {
            let (split, objects) = if k % 2 == 0 { (SceneSplit::TestSeen, 6) } else { (SceneSplit::TestNovel, 5) };
            let config = SceneConfig { min_objects: objects, max_objects: objects, ..SceneConfig::default() };
            let scene = Scene::generate(&library, split, &config, 1000 + k as u64).expect("scene");
            let image = render(&scene, camera, &pose, &CameraNoiseModel::default(), k as u64);
            let depth = DepthConfig { units_per_metre: 1000.0, ..DepthConfig::default() };
            let (mut points, _) =
                depth_to_cloud(&image.depth_mm, &Intrinsics::from(image.intrinsics), &depth).expect("cloud").valid_points();
            if let Some(want) = points_wanted {
                let stride = points.len() as f64 / want as f64;
                points = (0..want.min(points.len())).map(|i| points[(i as f64 * stride) as usize]).collect();
            }
            let mut options = PlanOptions::with_defaults(20);
            options.switching = Some(SwitchingPolicy::Learned);
            Frame {
                frame_id: format!("bench-{k}"),
                sequence: k as u64,
                input_points: points.len(),
                dropped_points: 0,
                points,
                camera_to_base: None,
                camera: None,
                known_supports: Vec::new(),
                workspace: None,
                options,
            }
        })
        .collect()
}

/// The machine line every benchmark prints above its table.
fn multigrasp_bench_machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| c.lines().find(|l| l.starts_with("model name")).and_then(|l| l.split(':').nth(1)).map(|s| s.trim().to_string()))
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    #[cfg(target_arch = "x86_64")]
    let avx512 = if std::arch::is_x86_feature_detected!("avx512f") { "yes" } else { "no" };
    #[cfg(not(target_arch = "x86_64"))]
    let avx512 = "n/a";
    format!("machine: {cpu}, {cores} cores, AVX-512 {avx512}")
}

fn median(v: &mut [Duration]) -> f64 {
    v.sort();
    v[v.len() / 2].as_secs_f64() * 1e3
}

/// `v` holds `frames` times per round, round after round: per frame the fastest round (the
/// one a shared machine disturbed least), then the median over frames, ms.
fn median_of_fastest(v: &[Duration], frames: usize) -> f64 {
    let mut fastest: Vec<Duration> = (0..frames).map(|f| v.iter().skip(f).step_by(frames).copied().min().unwrap_or_default()).collect();
    median(&mut fastest)
}

fn main() {
    let n = arg("--frames", 8);
    let repeats = arg("--repeats", 3);
    let check = arg_str("--check").unwrap_or_else(|| "seal".into());
    let on = Config::default();
    let mut off = Config::default();
    let post = &mut off.planner.multigraspnet.postprocess;
    // The stage timed, whether its gripper is the cup, and the two configurations' names.
    let (stage_name, vacuum, labels) = match check.as_str() {
        "seal" => {
            post.vacuum_seal.enabled = false;
            (&["vacuum_postprocess"][..], true, ["cup seal fit on (default)", "cup seal fit off"])
        }
        "collision" => {
            post.collision.cloud = CollisionCloud::Sampled;
            (&["parallel_postprocess"][..], false, ["collision check on the input cloud (default)", "on the sampled points"])
        }
        "safety" => {
            post.support.enabled = false;
            post.free_space.enabled = false;
            (&["support", "seed_patches", "free_space"][..], false, ["support and free-space checks on (default)", "both off"])
        }
        other => panic!("--check {other}: expected seal, collision or safety"),
    };
    let points_wanted = arg_str("--points").map(|v| v.parse().expect("--points N"));
    let frames = frames(n, points_wanted);
    let mean_points = frames.iter().map(|f| f.points.len()).sum::<usize>() / n.max(1);
    let mut planners = [build_planner(&on).expect("planner"), build_planner(&off).expect("planner")];
    let sink = EventSink::disabled();
    let mut stage: [Vec<Duration>; 2] = [Vec::new(), Vec::new()];
    let mut whole: [Vec<Duration>; 2] = [Vec::new(), Vec::new()];
    let mut kept = [0usize; 2];
    // Per stage of `stage_name`, the default configuration's times.
    let mut parts: Vec<Vec<Duration>> = vec![Vec::new(); stage_name.len()];
    for round in 0..=repeats {
        for frame in &frames {
            for (i, planner) in planners.iter_mut().enumerate() {
                let t = Instant::now();
                let outcome = planner.plan_batch(&[BatchItem { frame, events: &sink }]).pop().expect("one result").expect("plan");
                let elapsed = t.elapsed();
                if round == 0 {
                    kept[i] += if vacuum { outcome.vacuum.len() } else { outcome.parallel.len() };
                    continue; // warm-up round
                }
                whole[i].push(elapsed);
                let d = outcome.timings.stages.iter().filter(|(s, _)| stage_name.contains(s)).map(|(_, d)| *d).sum();
                if i == 0 {
                    for (k, name) in stage_name.iter().enumerate() {
                        parts[k].push(outcome.timings.stages.iter().filter(|(s, _)| s == name).map(|(_, d)| *d).sum());
                    }
                }
                stage[i].push(d);
            }
        }
    }
    println!("{check} check: {n} simulated cell frames ({mean_points} points on average), {repeats} rounds, default model");
    println!("{}", multigrasp_bench_machine());
    println!("| configuration | {}, median ms | whole plan, median ms | grasps kept (all frames) |", stage_name.join(" + "));
    println!("|---|---|---|---|");
    let mut wholes = [0.0; 2];
    for (i, name) in labels.iter().enumerate() {
        let s = median(&mut stage[i]);
        wholes[i] = median(&mut whole[i]);
        println!("| {name} | {s:.2} | {:.1} | {} |", wholes[i], kept[i]);
    }
    println!("whole plan, default / changed: {:.3}×", wholes[0] / wholes[1]);
    let fastest = median_of_fastest(&stage[0], n);
    if stage_name.len() > 1 {
        let each: Vec<String> = stage_name.iter().zip(parts.iter_mut()).map(|(n, v)| format!("{n} {:.2} ms", median(v))).collect();
        println!("default configuration, median per stage: {}", each.join(", "));
        let each: Vec<String> =
            stage_name.iter().zip(parts.iter()).map(|(name, v)| format!("{name} {:.2} ms", median_of_fastest(v, n))).collect();
        println!(
            "default configuration, per frame the fastest of {repeats} rounds, median over frames: {} (together {fastest:.2} ms)",
            each.join(", ")
        );
    } else {
        println!("default configuration, per frame the fastest of {repeats} rounds, median over frames: {fastest:.2} ms");
    }
}
