//! Runs a planner over the simulated dataset's scenes and writes its grasps in the
//! evaluator's prediction layout (`PRED/scene_XXXX/<camera>/{parallel,vacuum}/VVVV.npy`), so
//! that `multigrasp evaluate --predictions PRED` scores it in the paper's Table I layout.

use std::path::Path;

use anyhow::{Context, Result};
use multigrasp_geometry::depth::{DepthConfig, Intrinsics, depth_to_cloud};
use multigrasp_sim::camera::CameraKind;
use multigrasp_sim::dataset::Dataset;
use multigrasp_sim::eval::{FramePredictions, write_predictions};
use multigrasp_sim::grasp::{ParallelGrasp as SimParallel, VacuumGrasp as SimVacuum};
use multigrasp_sim::scene::SceneSplit;

use crate::frame::{Frame, PlanOptions};
use crate::plan::EventSink;
use crate::planner::{BatchItem, Planner};

/// Grasps kept per gripper and frame: the evaluator scores the top 50 after its own NMS.
pub const PREDICTED_GRASPS_PER_GRIPPER: usize = 100;

/// Plans every view of every scene of `splits` with `planner`; returns the frames written.
pub fn predict_dataset(
    planner: &mut dyn Planner,
    data: &Path,
    splits: &[SceneSplit],
    camera: CameraKind,
    out: &Path,
    min_points: usize,
) -> Result<usize> {
    let ds = Dataset::open(data).with_context(|| format!("opening dataset {}", data.display()))?;
    let mut written = 0;
    for &split in splits {
        for id in ds.scene_ids(split)? {
            for view in 0..ds.config.views_per_scene {
                let fd = ds.read_frame(id, camera, view)?;
                let intrinsics = Intrinsics::from(fd.meta.intrinsics);
                let config = DepthConfig { units_per_metre: fd.meta.factor_depth as f64, ..DepthConfig::default() };
                let (points, _) = depth_to_cloud(&fd.depth_mm, &intrinsics, &config)?.valid_points();
                let pred = if points.len() < min_points {
                    FramePredictions { parallel: Some(Vec::new()), vacuum: Some(Vec::new()) }
                } else {
                    let mut options = PlanOptions::with_defaults(PREDICTED_GRASPS_PER_GRIPPER);
                    options.switching = Some(crate::frame::SwitchingPolicy::None);
                    let frame = Frame {
                        frame_id: format!("scene_{id:04}/{view:04}"),
                        sequence: view as u64,
                        input_points: points.len(),
                        dropped_points: 0,
                        points,
                        camera_to_base: None,
                        workspace: None,
                        options,
                    };
                    let sink = EventSink::disabled();
                    let result = planner
                        .plan_batch(&[BatchItem { frame: &frame, events: &sink }])
                        .pop()
                        .context("planner returned no result")?;
                    let outcome = result.with_context(|| format!("planning {}", frame.frame_id))?;
                    FramePredictions {
                        parallel: Some(outcome.parallel.iter().map(SimParallel::from).collect()),
                        vacuum: Some(outcome.vacuum.iter().map(SimVacuum::from).collect()),
                    }
                };
                write_predictions(out, id, camera, view, &pred)?;
                written += 1;
            }
        }
    }
    Ok(written)
}
