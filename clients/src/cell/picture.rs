//! A picture of each plan the cell asked for (`--render DIR`): the cropped cloud from the
//! camera, the planner's grasps drawn as grippers and cups coloured by score, and the
//! switching mask of its maps, through `multigrasp_geometry::render`.

use std::path::Path;

use multigrasp_api::v1 as pb;
use multigrasp_geometry::Point;
use multigrasp_geometry::camera::CameraIntrinsics;
use multigrasp_geometry::grasp::GripperKind;
use multigrasp_geometry::gripper::GripperGeometry;
use multigrasp_geometry::render::{PlanScene, PointClass, picture_camera, render};

use super::CellError;
use crate::planner::grasps;

/// Width of a pick's picture, pixels.
pub const PICTURE_WIDTH: u32 = 800;

/// The maps' points with what the picture draws them as; empty without maps.
fn classified(maps: Option<&pb::GraspMaps>) -> Result<Vec<(Point, PointClass)>, CellError> {
    let Some(m) = maps else { return Ok(Vec::new()) };
    let n = m.num_points as usize;
    let bad = |reason: String| CellError::BadGrasp { field: "maps", reason };
    if m.points_xyz_le_f32.len() != 12 * n || m.gripper_u8.len() != n || !(m.support_u8.is_empty() || m.support_u8.len() == n) {
        return Err(bad(format!(
            "{n} points but {} point bytes, {} mask bytes, {} support bytes",
            m.points_xyz_le_f32.len(),
            m.gripper_u8.len(),
            m.support_u8.len()
        )));
    }
    let points = crate::planner::unpack_xyz(&m.points_xyz_le_f32).ok_or_else(|| bad("point bytes not a multiple of 12".into()))?;
    Ok(points
        .into_iter()
        .enumerate()
        .map(|(i, p)| {
            let class = match (m.support_u8.get(i).copied().unwrap_or(0), m.gripper_u8[i]) {
                (s, _) if s > 0 => PointClass::Support,
                (_, 1) => PointClass::Object(GripperKind::Parallel),
                (_, 2) => PointClass::Object(GripperKind::Vacuum),
                _ => PointClass::Other,
            };
            (p, class)
        })
        .collect())
}

/// Draws `plan` over `points` (the cloud sent, camera frame) and writes it to `path` as PNG.
pub fn write_plan_picture(path: &Path, points: &[Point], plan: &pb::FramePlan, gripper: GripperGeometry) -> Result<(), CellError> {
    let parallel: Vec<_> = plan.parallel_grasps.iter().map(grasps::parallel).collect::<Result<_, _>>()?;
    let vacuum: Vec<_> = plan.vacuum_grasps.iter().map(grasps::vacuum).collect::<Result<_, _>>()?;
    let classified = classified(plan.maps.as_ref())?;
    let scene = PlanScene { cloud: points, classified: &classified, parallel: &parallel, vacuum: &vacuum, gripper };
    let io = |reason: String| CellError::Picture { path: path.display().to_string(), reason };
    // A frame with nothing in front of the camera still gets its (empty) picture.
    let camera = picture_camera(points, None, PICTURE_WIDTH)
        .or_else(|| picture_camera(&[], Some(CameraIntrinsics::realsense_d435_640x360()), PICTURE_WIDTH))
        .ok_or_else(|| io("no camera to draw through".into()))?;
    let png = render(&scene, camera).to_png().map_err(|e| io(e.to_string()))?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| io(e.to_string()))?;
    }
    std::fs::write(path, png).map_err(|e| io(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_of_the_wrong_length_are_named() {
        let maps = pb::GraspMaps { num_points: 2, points_xyz_le_f32: vec![0; 24], gripper_u8: vec![1], ..Default::default() };
        assert!(matches!(classified(Some(&maps)), Err(CellError::BadGrasp { field: "maps", .. })));
        let ok = pb::GraspMaps {
            num_points: 2,
            points_xyz_le_f32: [0.1f32, 0.0, 0.5, 0.0, 0.1, 0.6].iter().flat_map(|v| v.to_le_bytes()).collect(),
            gripper_u8: vec![2, 0],
            support_u8: vec![0, 1],
            ..Default::default()
        };
        let c = classified(Some(&ok)).unwrap();
        assert_eq!(c, vec![([0.1, 0.0, 0.5], PointClass::Object(GripperKind::Vacuum)), ([0.0, 0.1, 0.6], PointClass::Support)]);
    }
}
