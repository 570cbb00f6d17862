//! How far a label grasp may move before it fails: the ground truth's best parallel grasps
//! of a split (as `evaluate` without predictions scores them), each shifted by `SHIFT_MM` in a
//! random direction, its approach tilted by `TILT_DEG` and turned in-plane by ±`TURN_DEG`,
//! written as predictions for `evaluate` or the `parallel_failures` example.
//!
//! `cargo run --release -p multigrasp-sim --example label_sensitivity -- DATA OUT SPLIT
//!  SHIFT_MM TILT_DEG TURN_DEG`

use std::path::PathBuf;

use multigrasp_geometry::grasp::ParallelGrasp;
use multigrasp_sim::camera::CameraKind;
use multigrasp_sim::dataset::{Dataset, FrameMeta, scene_dir};
use multigrasp_sim::eval::{FramePredictions, ground_truth_predictions, write_predictions};
use multigrasp_sim::scene::SceneSplit;
use nalgebra::{Rotation3, Unit, Vector3};
use rand::{Rng, SeedableRng};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    if a.len() != 6 {
        return Err("usage: label_sensitivity DATA OUT SPLIT SHIFT_MM TILT_DEG TURN_DEG".into());
    }
    let ds = Dataset::open(&PathBuf::from(&a[0]))?;
    let out = PathBuf::from(&a[1]);
    let split = <SceneSplit as clap::ValueEnum>::from_str(&a[2], true)?;
    let shift = a[3].parse::<f32>()? * 1e-3;
    let tilt = a[4].parse::<f32>()?.to_radians();
    let turn = a[5].parse::<f32>()?.to_radians();
    let camera = CameraKind::Realsense640x360;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    for id in ds.scene_ids(split)? {
        for view in 0..ds.read_scene_record(id)?.views {
            let meta_path = scene_dir(&ds.root, id).join(camera.name()).join("meta").join(format!("{view:04}.json"));
            let meta: FrameMeta = serde_json::from_str(&std::fs::read_to_string(meta_path)?)?;
            let mut pred = ground_truth_predictions(&ds, id, &meta)?;
            for g in pred.parallel.iter_mut().flatten() {
                let dir = Vector3::from_fn(|_, _| rng.random::<f32>() - 0.5).normalize();
                g.center += dir * shift;
                let approach = g.approach;
                let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
                let r = Rotation3::from_axis_angle(&Unit::new_normalize(approach), sign * turn)
                    * Rotation3::from_axis_angle(&Unit::new_normalize(approach.cross(&dir)), tilt);
                *g = ParallelGrasp::from_rotation(g.center, &(r * g.rotation()), g.width, g.depth, g.score, g.object_id);
            }
            let pred = FramePredictions { parallel: pred.parallel, vacuum: Some(Vec::new()) };
            write_predictions(&out, id, camera, view, &pred)?;
        }
    }
    Ok(())
}
