//! From a validated frame to the points a planner works on: workspace crop, then a
//! deterministic subsample to the planner's point budget.

use multigrasp_geometry::Point;
use multigrasp_geometry::depth::{crop_indices, sample_indices};

use crate::error::PlanError;
use crate::frame::Frame;

/// Crops to the workspace and samples at most `sample_points` points (seeded, so the same
/// frame always gives the same sample). Fewer than `min_points` left is an error naming
/// the field that removed them.
pub fn crop_and_sample(frame: &Frame, sample_points: usize, min_points: usize, seed: u64) -> Result<Vec<Point>, PlanError> {
    let cropped: Vec<Point> = match &frame.workspace {
        None => frame.points.clone(),
        Some(ws) => {
            let idx = crop_indices(&frame.points, &ws.bbox, &ws.frame).map_err(|e| PlanError::invalid("workspace", e.to_string()))?;
            idx.iter().map(|&i| frame.points[i as usize]).collect()
        }
    };
    if cropped.len() < min_points.max(1) {
        let field = if frame.workspace.is_some() { "workspace" } else { "input" };
        return Err(PlanError::invalid(field, format!("{} points left after cropping; at least {} are needed", cropped.len(), min_points)));
    }
    if cropped.len() <= sample_points {
        return Ok(cropped);
    }
    let idx = sample_indices(cropped.len(), sample_points, seed).map_err(|e| PlanError::Internal(e.to_string()))?;
    Ok(idx.iter().map(|&i| cropped[i as usize]).collect())
}
