//! Runs a planner over the simulated dataset's scenes and writes its grasps in the
//! evaluator's prediction layout (`PRED/scene_XXXX/<camera>/{parallel,vacuum}/VVVV.npy`), so
//! that `multigrasp evaluate --predictions PRED` scores it in the paper's Table I layout.
//! The planner runs in-process, or behind a running server reached over `PlanStream`.

use std::path::Path;

use anyhow::{Context, Result, bail};
use futures::StreamExt;
use multigrasp_api::v1 as pb;
use multigrasp_clients::planner::{ClientError, PlannerClient, cloud_request, grasps};
use multigrasp_geometry::Point;
use multigrasp_geometry::camera::CameraIntrinsics;
use multigrasp_geometry::depth::{DepthConfig, Intrinsics, depth_to_cloud};
use multigrasp_sim::camera::CameraKind;
use multigrasp_sim::dataset::Dataset;
use multigrasp_sim::eval::{FramePredictions, write_predictions};
use multigrasp_sim::scene::SceneSplit;

use crate::frame::{Frame, PlanOptions};
use crate::plan::EventSink;
use crate::planner::{BatchItem, Planner};

/// Grasps kept per gripper and frame: the evaluator scores the top 50 after its own NMS.
pub const PREDICTED_GRASPS_PER_GRIPPER: usize = 100;
/// Views read ahead of the server's answers (the stream's send window absorbs the rest).
const VIEWS_READ_AHEAD: usize = 4;

/// One view of one scene, as the camera saw it.
pub(crate) struct View {
    pub scene: u32,
    pub view: usize,
    pub points: Vec<Point>,
    /// Per point, the label image's value: library object id + 1, 0 for table and background.
    pub labels: Vec<u16>,
    /// The camera that took the view.
    pub camera: CameraIntrinsics,
}

impl View {
    fn frame_id(&self) -> String {
        format!("scene_{:04}/{:04}", self.scene, self.view)
    }
}

/// Every view of `splits`, in scene then view order, as a cloud from its depth image.
pub(crate) fn views<'a>(ds: &'a Dataset, splits: &'a [SceneSplit], camera: CameraKind) -> Result<impl Iterator<Item = Result<View>> + 'a> {
    let mut keys = Vec::new();
    for &split in splits {
        for id in ds.scene_ids(split)? {
            keys.extend((0..ds.config.views_per_scene).map(move |v| (id, v)));
        }
    }
    Ok(keys.into_iter().map(move |(scene, view)| {
        let fd = ds.read_frame(scene, camera, view)?;
        let intrinsics = Intrinsics::from(fd.meta.intrinsics);
        let config = DepthConfig { units_per_metre: fd.meta.factor_depth as f64, ..DepthConfig::default() };
        let (points, pixels) = depth_to_cloud(&fd.depth_mm, &intrinsics, &config)?.valid_points();
        let labels = pixels.iter().map(|&i| fd.label.get(i as usize).copied().unwrap_or(0)).collect();
        Ok(View { scene, view, points, labels, camera: fd.meta.intrinsics })
    }))
}

fn empty() -> FramePredictions {
    FramePredictions { parallel: Some(Vec::new()), vacuum: Some(Vec::new()) }
}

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
    for v in views(&ds, splits, camera)? {
        let v = v?;
        let pred = if v.points.len() < min_points {
            empty()
        } else {
            let mut options = PlanOptions::with_defaults(PREDICTED_GRASPS_PER_GRIPPER);
            options.switching = Some(crate::frame::SwitchingPolicy::None);
            let frame = Frame {
                frame_id: v.frame_id(),
                sequence: v.view as u64,
                input_points: v.points.len(),
                dropped_points: 0,
                points: v.points,
                camera_to_base: None,
                camera: Some(v.camera),
                known_supports: Vec::new(),
                workspace: None,
                options,
            };
            let sink = EventSink::disabled();
            let result = planner.plan_batch(&[BatchItem { frame: &frame, events: &sink }]).pop().context("planner returned no result")?;
            let outcome = result.with_context(|| format!("planning {}", frame.frame_id))?;
            FramePredictions { parallel: Some(outcome.parallel), vacuum: Some(outcome.vacuum) }
        };
        write_predictions(out, v.scene, camera, v.view, &pred)?;
        written += 1;
    }
    Ok(written)
}

/// The same options as the in-process run, on the wire.
fn wire_options() -> pb::PlanOptions {
    pb::PlanOptions {
        max_grasps_per_gripper: PREDICTED_GRASPS_PER_GRIPPER as u32,
        switching: pb::SwitchingPolicy::None as i32,
        ..Default::default()
    }
}

fn predictions(plan: &pb::FramePlan) -> Result<FramePredictions> {
    let parallel = plan.parallel_grasps.iter().map(grasps::parallel);
    let vacuum = plan.vacuum_grasps.iter().map(grasps::vacuum);
    Ok(FramePredictions {
        parallel: Some(parallel.collect::<Result<_, _>>().with_context(|| format!("answer for {}", plan.frame_id))?),
        vacuum: Some(vacuum.collect::<Result<_, _>>().with_context(|| format!("answer for {}", plan.frame_id))?),
    })
}

/// Streams every view of `splits` through the server behind `client` (one `PlanStream`,
/// answers in order) and writes the same prediction files as `predict_dataset`; returns the
/// frames written. Views with fewer points than the server's `min_points` get empty
/// predictions without a round trip, as in-process.
pub async fn predict_dataset_via_server(
    client: &PlannerClient,
    data: &Path,
    splits: &[SceneSplit],
    camera: CameraKind,
    out: &Path,
) -> Result<usize> {
    let info = client.model_info().await.context("asking the server for its model info")?;
    let min_points = info.limits.as_ref().map_or(0, |l| l.min_points as usize);
    let (req_tx, req_rx) = tokio::sync::mpsc::channel::<pb::PlanRequest>(VIEWS_READ_AHEAD);
    // Which view each request was, in send order (answers come back in the same order).
    let (key_tx, mut key_rx) = tokio::sync::mpsc::unbounded_channel::<(u32, usize, String)>();
    let reader = {
        let (data, out, splits) = (data.to_path_buf(), out.to_path_buf(), splits.to_vec());
        // Depth decoding is blocking work: off the async runtime.
        tokio::task::spawn_blocking(move || -> Result<usize> {
            let ds = Dataset::open(&data).with_context(|| format!("opening dataset {}", data.display()))?;
            let mut skipped = 0;
            for (sequence, v) in views(&ds, &splits, camera)?.enumerate() {
                let v = v?;
                if v.points.len() < min_points {
                    write_predictions(&out, v.scene, camera, v.view, &empty())?;
                    skipped += 1;
                    continue;
                }
                let id = v.frame_id();
                let mut req = cloud_request(&id, sequence as u64, &v.points, wire_options());
                // The camera goes with the cloud, so the server's free-space check uses the
                // same pixel grid as in-process.
                if let Some(pb::plan_request::Input::Cloud(c)) = req.input.as_mut() {
                    let k = v.camera;
                    c.intrinsics = Some(pb::CameraIntrinsics { fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy });
                    (c.image_width, c.image_height) = (k.width, k.height);
                }
                if key_tx.send((v.scene, v.view, id)).is_err() || req_tx.blocking_send(req).is_err() {
                    bail!("the answer side stopped early");
                }
            }
            Ok(skipped)
        })
    };
    let mut answers = client.plan_stream(tokio_stream::wrappers::ReceiverStream::new(req_rx));
    let mut written = 0;
    while let Some(answer) = answers.next().await {
        let (scene, view, id) = key_rx.recv().await.context("an answer without a request")?;
        let plan = answer.map_err(|e: ClientError| anyhow::anyhow!(e)).with_context(|| format!("planning {id}"))?;
        write_predictions(out, scene, camera, view, &predictions(&plan)?)?;
        written += 1;
    }
    let skipped = reader.await.context("dataset reader")??;
    Ok(written + skipped)
}
