//! Why scored parallel grasps fail: the evaluator's selection of a prediction directory (NMS,
//! top per object, top 50 per frame) executed by the grasp physics, outcomes counted by kind.
//!
//! `cargo run --release -p multigrasp-sim --example parallel_failures -- DATA PRED [SPLIT]`
//! (SPLIT: train, test_seen, test_similar, test_novel; default test_seen).

use std::collections::BTreeMap;
use std::path::PathBuf;

use multigrasp_sim::camera::CameraKind;
use multigrasp_sim::dataset::{Dataset, FrameMeta};
use multigrasp_sim::eval::{EvalConfig, camera_pose, read_predictions, select_parallel};
use multigrasp_sim::grasp_physics::{ScenePoints, execute_parallel};
use multigrasp_sim::scene::SceneSplit;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(data), Some(pred)) = (args.first(), args.get(1)) else {
        return Err("usage: parallel_failures DATA PRED [SPLIT]".into());
    };
    let split = <SceneSplit as clap::ValueEnum>::from_str(args.get(2).map(String::as_str).unwrap_or("test_seen"), true)?;
    let ds = Dataset::open(&PathBuf::from(data))?;
    let cfg = EvalConfig::default();
    let camera = CameraKind::Realsense640x360;
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for id in ds.scene_ids(split)? {
        let scene = ds.scene(id)?;
        let points = ScenePoints::new(&scene);
        for view in 0..ds.read_scene_record(id)?.views {
            let meta: FrameMeta = serde_json::from_str(&std::fs::read_to_string(
                multigrasp_sim::dataset::scene_dir(&ds.root, id).join(camera.name()).join("meta").join(format!("{view:04}.json")),
            )?)?;
            let pose = camera_pose(&meta);
            let pred = read_predictions(&PathBuf::from(pred), id, camera, view)?;
            let world: Vec<_> = pred.parallel.unwrap_or_default().iter().map(|g| g.transformed(&pose)).collect();
            for (g, obj) in select_parallel(&points, &world, &cfg) {
                let kind = if obj.is_none() {
                    "not near an object".to_string()
                } else {
                    let out = execute_parallel(&scene, &points, &g, &cfg.gripper);
                    match (out.failure, out.mu_min) {
                        (Some(f), _) => format!("{f:?}"),
                        (None, Some(mu)) if out.success => format!("success (μ_min {:.1})", mu),
                        (None, _) => "not force-closed at the object's friction".to_string(),
                    }
                };
                *counts.entry(kind).or_default() += 1;
            }
        }
    }
    let total: usize = counts.values().sum();
    for (k, n) in &counts {
        println!("{n:>6}  {:>5.1} %  {k}", 100.0 * *n as f64 / total.max(1) as f64);
    }
    println!("{total:>6}  scored grasps");
    Ok(())
}
