//! Prediction files in graspnetAPI / suctionnetAPI rows, one `.npy` per frame and gripper.

use super::FramePredictions;
use crate::camera::CameraKind;
use crate::error::{Result, SimError};
use multigrasp_geometry::grasp::{GRASPNET_ROW_LEN, ParallelGrasp, SUCTION_ROW_LEN, VacuumGrasp};
use nalgebra::Vector3;
use std::path::Path;

/// Shortest suction normal a prediction row may carry (the evaluator normalises it).
const MIN_NORMAL_NORM: f32 = 1e-9;

/// Reads prediction files of a frame: `<dir>/scene_XXXX/<camera>/parallel/VVVV.npy` (N×17
/// graspnetAPI rows) and `.../vacuum/VVVV.npy` (N×7 suction rows), camera frame. A missing
/// file means that gripper was not predicted.
pub fn read_predictions(dir: &Path, scene_id: u32, camera: CameraKind, view: usize) -> Result<FramePredictions> {
    let base = dir.join(format!("scene_{scene_id:04}")).join(camera.name());
    let parallel = read_rows(&base.join("parallel"), view, "non-finite value", |r: &[f32; GRASPNET_ROW_LEN]| {
        r.iter().all(|v| v.is_finite()).then(|| ParallelGrasp::from_graspnet_row(r))
    })?;
    // A normal too short to give a direction is as unusable as a non-finite value.
    let vacuum = read_rows(&base.join("vacuum"), view, "non-finite value or zero normal", |r: &[f32; SUCTION_ROW_LEN]| {
        let usable = r.iter().all(|v| v.is_finite()) && Vector3::new(r[1], r[2], r[3]).norm() > MIN_NORMAL_NORM;
        usable.then(|| VacuumGrasp::from_suction_row(r))
    })?;
    Ok(FramePredictions { parallel, vacuum })
}

/// The `(N, W)` rows of `dir/VVVV.npy` through `parse` (`None` for a row that cannot be used,
/// an error naming it); `None` when the file is missing.
fn read_rows<const W: usize, G>(dir: &Path, view: usize, reason: &str, parse: impl Fn(&[f32; W]) -> Option<G>) -> Result<Option<Vec<G>>> {
    let path = dir.join(format!("{view:04}.npy"));
    if !path.exists() {
        return Ok(None);
    }
    let (shape, data) = crate::io::read_npy::<f32>(&path)?;
    if !(shape.len() == 2 && shape[1] as usize == W || shape.len() == 1 && shape[0] == 0) {
        return Err(SimError::format(&path, format!("expected (N, {W}), found {shape:?}")));
    }
    let (rows, _) = data.as_chunks::<W>();
    let grasps = rows
        .iter()
        .enumerate()
        .map(|(i, r)| parse(r).ok_or_else(|| SimError::Prediction { path: dir.to_path_buf(), row: i, reason: reason.into() }));
    grasps.collect::<Result<Vec<_>>>().map(Some)
}

/// Writes predictions in the layout `read_predictions` reads.
pub fn write_predictions(dir: &Path, scene_id: u32, camera: CameraKind, view: usize, pred: &FramePredictions) -> Result<()> {
    let base = dir.join(format!("scene_{scene_id:04}")).join(camera.name());
    if let Some(p) = &pred.parallel {
        let rows: Vec<f32> = p.iter().flat_map(|g| g.to_graspnet_row()).collect();
        crate::io::write_npy(&base.join("parallel").join(format!("{view:04}.npy")), &[p.len() as u64, GRASPNET_ROW_LEN as u64], &rows)?;
    }
    if let Some(v) = &pred.vacuum {
        let rows: Vec<f32> = v.iter().flat_map(|g| g.to_suction_row()).collect();
        crate::io::write_npy(&base.join("vacuum").join(format!("{view:04}.npy")), &[v.len() as u64, SUCTION_ROW_LEN as u64], &rows)?;
    }
    Ok(())
}
