//! Vacuum candidates from local planarity: a suction cup seals on a flat patch that faces
//! the camera (the side the arm comes from).

use multigrasp_geometry::Point;
use multigrasp_geometry::grasp::VacuumGrasp;
use multigrasp_geometry::nalgebra::{Point3, Vector3};
use multigrasp_geometry::neighbors::KdTree;
use multigrasp_geometry::normals::{NormalEstimate, NormalQuality};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VacuumConfig {
    /// Surface variation λ_min/Σλ at which planarity reaches 0 (a 1 cm-radius patch of a
    /// 3 cm sphere is ≈ 0.02; sensor noise on a plane ≈ 0.002).
    pub max_curvature: f32,
    /// Largest angle between the normal and the direction to the camera, degrees.
    pub max_tilt_deg: f32,
    /// Fewest neighbours for a trustworthy patch (the cup needs support all round).
    pub min_neighbours: u32,
}

impl Default for VacuumConfig {
    fn default() -> Self {
        VacuumConfig { max_curvature: 0.03, max_tilt_deg: 60.0, min_neighbours: 12 }
    }
}

/// Object points with their normals and instances, shared by both analytic grippers.
pub struct ObjectScene<'a> {
    pub points: &'a [Point],
    pub normals: &'a [NormalEstimate],
    pub instance: &'a [Option<u32>],
    pub tree: &'a KdTree,
}

/// Vacuum score of one object point: planarity × cosine of the tilt to the camera.
pub fn score(p: &Point, n: &NormalEstimate, config: &VacuumConfig) -> f32 {
    if n.quality != NormalQuality::Good || n.neighbours < config.min_neighbours {
        return 0.0;
    }
    let to_camera = -Vector3::new(p[0], p[1], p[2]);
    let dist = to_camera.norm();
    if dist == 0.0 {
        return 0.0;
    }
    let facing = Vector3::new(n.normal[0], n.normal[1], n.normal[2]).dot(&to_camera) / dist;
    if facing < config.max_tilt_deg.to_radians().cos() {
        return 0.0;
    }
    let planarity = (1.0 - n.curvature / config.max_curvature).clamp(0.0, 1.0);
    planarity * facing
}

/// Candidates at every object point with a positive score, and the per-point scores.
pub fn plan(scene: &ObjectScene<'_>, config: &VacuumConfig) -> (Vec<VacuumGrasp>, Vec<f32>) {
    let scores: Vec<f32> = scene.points.iter().zip(scene.normals).map(|(p, n)| score(p, n, config)).collect();
    let grasps = scores
        .iter()
        .enumerate()
        .filter(|(i, s)| **s > 0.0 && scene.instance[*i].is_some())
        .map(|(i, s)| {
            let p = scene.points[i];
            let n = scene.normals[i].normal;
            VacuumGrasp {
                contact: Point3::new(p[0], p[1], p[2]),
                normal: Vector3::new(n[0], n[1], n[2]),
                score: *s,
                object_id: scene.instance[i],
            }
        })
        .collect();
    (grasps, scores)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn est(normal: Point, curvature: f32) -> NormalEstimate {
        NormalEstimate { normal, curvature, neighbours: 30, quality: NormalQuality::Good }
    }

    #[test]
    fn flat_patch_facing_the_camera_scores_high() {
        let c = VacuumConfig::default();
        let s = score(&[0.0, 0.0, 0.6], &est([0.0, 0.0, -1.0], 0.0), &c);
        assert!((s - 1.0).abs() < 1e-6);
        // Half the curvature budget: planarity 0.5.
        let s = score(&[0.0, 0.0, 0.6], &est([0.0, 0.0, -1.0], 0.015), &c);
        assert!((s - 0.5).abs() < 1e-5);
    }

    #[test]
    fn tilted_curved_or_sparse_patches_score_zero() {
        let c = VacuumConfig::default();
        // Normal perpendicular to the view ray.
        assert_eq!(score(&[0.0, 0.0, 0.6], &est([1.0, 0.0, 0.0], 0.0), &c), 0.0);
        assert_eq!(score(&[0.0, 0.0, 0.6], &est([0.0, 0.0, -1.0], 0.05), &c), 0.0);
        let mut sparse = est([0.0, 0.0, -1.0], 0.0);
        sparse.neighbours = 3;
        assert_eq!(score(&[0.0, 0.0, 0.6], &sparse, &c), 0.0);
    }
}
