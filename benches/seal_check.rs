//! What the cup seal fit (`postprocess::seal`) costs a frame: the embedded default model
//! plans simulated cell frames (the cell's camera over 6-object test_seen / 5-object
//! test_novel scenes) with the check on and off, alternating, in the same run. Prints the
//! median vacuum post-processing stage and the median whole plan of each, and their ratio.
//!
//! cargo bench -p multigrasp --bench seal_check [-- --frames N --repeats N]

use std::time::{Duration, Instant};

use multigrasp::config::Config;
use multigrasp::frame::{Frame, PlanOptions, SwitchingPolicy};
use multigrasp::plan::EventSink;
use multigrasp::planner::{BatchItem, build_planner};
use multigrasp_geometry::depth::{DepthConfig, Intrinsics, depth_to_cloud};
use multigrasp_geometry::nalgebra::Point3;
use multigrasp_sim::camera::{CameraKind, CameraNoiseModel, look_at, render};
use multigrasp_sim::objects::ObjectLibrary;
use multigrasp_sim::scene::{Scene, SceneConfig, SceneSplit};

/// The cell's camera (`CellLayout::default()` in `clients/`): 70 cm over the table centre.
const CAMERA_EYE: [f32; 3] = [0.05, 0.0, 0.70];

fn arg(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn frames(n: usize) -> Vec<Frame> {
    let library = ObjectLibrary::standard().expect("object library");
    let pose = look_at(&Point3::from(CAMERA_EYE), &Point3::origin(), std::f32::consts::PI);
    (0..n)
        .map(|k| {
            let (split, objects) = if k % 2 == 0 { (SceneSplit::TestSeen, 6) } else { (SceneSplit::TestNovel, 5) };
            let config = SceneConfig { min_objects: objects, max_objects: objects, ..SceneConfig::default() };
            let scene = Scene::generate(&library, split, &config, 1000 + k as u64).expect("scene");
            let image = render(&scene, CameraKind::Realsense640x360, &pose, &CameraNoiseModel::default(), k as u64);
            let depth = DepthConfig { units_per_metre: 1000.0, ..DepthConfig::default() };
            let (points, _) = depth_to_cloud(&image.depth_mm, &Intrinsics::from(image.intrinsics), &depth).expect("cloud").valid_points();
            let mut options = PlanOptions::with_defaults(20);
            options.switching = Some(SwitchingPolicy::Learned);
            Frame {
                frame_id: format!("bench-{k}"),
                sequence: k as u64,
                input_points: points.len(),
                dropped_points: 0,
                points,
                camera_to_base: None,
                workspace: None,
                options,
            }
        })
        .collect()
}

fn median(v: &mut [Duration]) -> f64 {
    v.sort();
    v[v.len() / 2].as_secs_f64() * 1e3
}

fn main() {
    let n = arg("--frames", 8);
    let repeats = arg("--repeats", 3);
    let frames = frames(n);
    let mean_points = frames.iter().map(|f| f.points.len()).sum::<usize>() / n.max(1);
    let on = Config::default();
    let mut off = Config::default();
    off.planner.multigraspnet.postprocess.vacuum_seal.enabled = false;
    let mut planners = [build_planner(&on).expect("planner"), build_planner(&off).expect("planner")];
    let sink = EventSink::disabled();
    let mut stage: [Vec<Duration>; 2] = [Vec::new(), Vec::new()];
    let mut whole: [Vec<Duration>; 2] = [Vec::new(), Vec::new()];
    let mut kept = [0usize; 2];
    for round in 0..=repeats {
        for frame in &frames {
            for (i, planner) in planners.iter_mut().enumerate() {
                let t = Instant::now();
                let outcome = planner.plan_batch(&[BatchItem { frame, events: &sink }]).pop().expect("one result").expect("plan");
                let elapsed = t.elapsed();
                if round == 0 {
                    kept[i] += outcome.vacuum.len();
                    continue; // warm-up round
                }
                whole[i].push(elapsed);
                let vacuum = outcome.timings.stages.iter().filter(|(s, _)| *s == "vacuum_postprocess").map(|(_, d)| *d).sum();
                stage[i].push(vacuum);
            }
        }
    }
    println!("seal check: {n} simulated cell frames ({mean_points} points on average), {repeats} rounds, default model");
    println!("| cup seal fit | vacuum post-processing, median ms | whole plan, median ms | vacuum grasps kept (all frames) |");
    println!("|---|---|---|---|");
    let mut wholes = [0.0; 2];
    for (i, name) in ["on (default)", "off"].iter().enumerate() {
        let s = median(&mut stage[i]);
        wholes[i] = median(&mut whole[i]);
        println!("| {name} | {s:.2} | {:.1} | {} |", wholes[i], kept[i]);
    }
    println!("whole plan, on / off: {:.3}×", wholes[0] / wholes[1]);
}
