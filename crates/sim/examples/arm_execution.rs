//! How a gripper with fixed fingers executes the grasps the evaluator accepts: the ground
//! truth's best parallel grasps of a split (the first 20 per frame) that succeed in the
//! evaluator, executed step by step as the simulated arm does: the pad contact model on the
//! same grasp, the fingers opened `MARGIN` wider, fingers of one length (the tip at the
//! planned tip, `FINGER_DEPTH` past the physics' centre) with each contact model, and with
//! up to 2 mm / 2° of execution error. Prints the share that still succeeds and why the rest
//! fail.
//!
//! `cargo run --release -p multigrasp-sim --example arm_execution -- DATA SPLIT
//!  [FINGER_DEPTH=0.04] [MARGIN=0.01]` (metres; SPLIT: train, test_seen, test_similar, test_novel)

use std::path::PathBuf;

use multigrasp_geometry::grasp::ParallelGrasp;
use multigrasp_sim::camera::CameraKind;
use multigrasp_sim::dataset::{Dataset, FrameMeta, scene_dir};
use multigrasp_sim::eval::{camera_pose, ground_truth_predictions};
use multigrasp_sim::grasp_physics::{ContactModel, GripperModel, ScenePoints, execute_parallel};
use multigrasp_sim::scene::SceneSplit;
use nalgebra::{Rotation3, Unit, Vector3};
use rand::{Rng, SeedableRng};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    if a.len() < 2 {
        return Err("usage: arm_execution DATA SPLIT [FINGER_DEPTH] [MARGIN]".into());
    }
    let ds = Dataset::open(&PathBuf::from(&a[0]))?;
    let split = <SceneSplit as clap::ValueEnum>::from_str(&a[1], true)?;
    let finger_depth: f32 = a.get(2).map(|s| s.parse()).transpose()?.unwrap_or(0.04);
    let margin: f32 = a.get(3).map(|s| s.parse()).transpose()?.unwrap_or(0.01);
    let camera = CameraKind::Realsense640x360;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let line = GripperModel::default();
    let pads = GripperModel { contact: ContactModel::FlatPads, ..GripperModel::default() };
    let names =
        ["evaluator", "pads same grasp", "+margin", "+fixed finger (line)", "+fixed finger (pads)", "+noise (line)", "+noise (pads)"];
    let mut ok = vec![0usize; names.len()];
    let mut total = 0usize;
    let mut why: Vec<std::collections::BTreeMap<String, usize>> = vec![Default::default(); names.len()];
    for id in ds.scene_ids(split)? {
        let scene = ds.scene(id)?;
        let points = ScenePoints::new(&scene);
        for view in 0..ds.read_scene_record(id)?.views {
            let meta: FrameMeta = serde_json::from_str(&std::fs::read_to_string(
                scene_dir(&ds.root, id).join(camera.name()).join("meta").join(format!("{view:04}.json")),
            )?)?;
            let pose = camera_pose(&meta);
            let pred = ground_truth_predictions(&ds, id, &meta)?;
            for g in pred.parallel.iter().flatten().take(20) {
                let g = g.transformed(&pose);
                if !execute_parallel(&scene, &points, &g, &line).success {
                    continue;
                }
                total += 1;
                let approach = g.approach;
                let tip = g.center + approach * g.depth;
                let wide = ParallelGrasp { width: (g.width + margin).min(line.max_width), ..g };
                let fixed = ParallelGrasp { center: tip - approach * finger_depth, depth: finger_depth, ..wide };
                let dir = Vector3::from_fn(|_, _| rng.random::<f32>() - 0.5).normalize();
                let axis = Vector3::from_fn(|_, _| rng.random::<f32>() - 0.5).normalize();
                let r = Rotation3::from_axis_angle(&Unit::new_normalize(axis), rng.random_range(-1.0f32..1.0) * 2f32.to_radians());
                let noisy = ParallelGrasp::from_rotation(
                    tip + dir * 0.002 * rng.random::<f32>() - (r.matrix() * approach) * finger_depth,
                    &(r * g.rotation()),
                    fixed.width,
                    fixed.depth,
                    fixed.score,
                    None,
                );
                let cases = [(&g, &line), (&g, &pads), (&wide, &line), (&fixed, &line), (&fixed, &pads), (&noisy, &line), (&noisy, &pads)];
                for (k, (grasp, model)) in cases.iter().enumerate() {
                    let out = execute_parallel(&scene, &points, grasp, model);
                    if out.success {
                        ok[k] += 1;
                    } else {
                        *why[k].entry(format!("{:?}", out.failure)).or_insert(0usize) += 1;
                    }
                }
            }
        }
    }
    println!("{total} ground-truth grasps that succeed in the evaluator (finger depth {finger_depth} m, margin {margin} m)");
    for (n, k) in names.iter().zip(&ok) {
        println!("{n:24} {:5.1} %", 100.0 * *k as f32 / total.max(1) as f32);
    }
    for (n, w) in names.iter().zip(&why) {
        println!("{n:24} {w:?}");
    }
    Ok(())
}
