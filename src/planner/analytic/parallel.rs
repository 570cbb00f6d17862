//! Parallel candidates by antipodal sampling: two contacts whose normal lines both lie
//! within the friction cone of the line joining them hold the object by friction alone
//! (force closure of a two-finger grasp). Normals of a single view are sign-ambiguous at
//! silhouettes, so the cone test uses normal lines (|cos|), as contact normals are meant.

use multigrasp_geometry::fps::farthest_point_sampling;
use multigrasp_geometry::grasp::{PARALLEL_MAX_WIDTH, ParallelGrasp};
use multigrasp_geometry::nalgebra::{Matrix3, Point3, Rotation3, Vector3};
use multigrasp_geometry::normals::NormalQuality;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::vacuum::ObjectScene;
use crate::error::PlanError;

/// GSNet scores a grasp `1.1 − μ` (μ the friction coefficient it needs), so the best
/// grasp scores 1 at μ = 0.1.
pub const SCORE_OFFSET: f32 = 1.1;
/// Smallest μ credited: below it every grasp is equally good.
pub const MIN_FRICTION: f32 = 0.1;

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AntipodalConfig {
    /// Seeds spread over the object points by farthest point sampling.
    pub seeds: usize,
    /// Largest finger opening, metres.
    pub max_width_m: f32,
    /// Pairs needing more friction than this are discarded (graspnetAPI's largest μ).
    pub max_friction: f32,
    /// Opening beyond the contact distance, per side, metres.
    pub finger_clearance_m: f32,
    /// Grasp depth past the closing line, metres (GSNet's middle depth bin).
    pub depth_m: f32,
    /// Best pairs kept per seed.
    pub pairs_per_seed: usize,
    /// Closer contacts than this are one contact, metres.
    pub min_contact_distance_m: f32,
}

impl Default for AntipodalConfig {
    fn default() -> Self {
        AntipodalConfig {
            seeds: 256,
            max_width_m: PARALLEL_MAX_WIDTH,
            max_friction: 1.2,
            finger_clearance_m: 0.005,
            depth_m: 0.02,
            pairs_per_seed: 2,
            min_contact_distance_m: 0.005,
        }
    }
}

/// Smallest friction coefficient making the pair (p, n_p), (q, n_q) force-closed: tan of
/// the larger angle between a normal line and the closing line. `None` when a normal line
/// is perpendicular to the closing line.
pub fn min_friction(p: &Vector3<f32>, n_p: &Vector3<f32>, q: &Vector3<f32>, n_q: &Vector3<f32>) -> Option<f32> {
    let d = q - p;
    let len = d.norm();
    if len == 0.0 {
        return None;
    }
    let d = d / len;
    let cos = n_p.dot(&d).abs().min(n_q.dot(&d).abs()).min(1.0);
    if cos <= 1e-6 {
        return None;
    }
    Some((1.0 - cos * cos).sqrt() / cos)
}

/// The grasp closing along p→q, approaching as close to the camera's view ray as the
/// closing axis allows (the arm reaches from the camera side).
pub fn pair_grasp(p: &Vector3<f32>, q: &Vector3<f32>, mu: f32, config: &AntipodalConfig, object_id: Option<u32>) -> Option<ParallelGrasp> {
    let center = (p + q) * 0.5;
    let closing = (q - p).normalize();
    let view = center.normalize();
    let mut approach = view - closing * view.dot(&closing);
    if approach.norm() < 1e-3 {
        // Closing along the view ray: any perpendicular approach will do.
        approach = closing.cross(&Vector3::x());
        if approach.norm() < 1e-3 {
            approach = closing.cross(&Vector3::y());
        }
    }
    let approach = approach.normalize();
    let z = approach.cross(&closing);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[approach, closing, z]));
    let width = (q - p).norm() + 2.0 * config.finger_clearance_m;
    if width > config.max_width_m {
        return None;
    }
    let score = SCORE_OFFSET - mu.max(MIN_FRICTION);
    Some(ParallelGrasp::from_rotation(Point3::from(center), &rotation, width, config.depth_m, score, object_id))
}

/// What the antipodal search found in one frame.
pub struct AntipodalPlan {
    pub grasps: Vec<ParallelGrasp>,
    /// The best score found at each seed: (index into the object points, score).
    pub seed_scores: Vec<(u32, f32)>,
}

/// Antipodal candidates and the best score found at each seed.
pub fn plan(scene: &ObjectScene<'_>, config: &AntipodalConfig) -> Result<AntipodalPlan, PlanError> {
    let seeds = farthest_point_sampling(scene.points, config.seeds.min(scene.points.len()))
        .map_err(|e| PlanError::Internal(format!("farthest point sampling: {e}")))?;
    let vec = |i: usize| Vector3::new(scene.points[i][0], scene.points[i][1], scene.points[i][2]);
    let normal = |i: usize| {
        let n = scene.normals[i].normal;
        Vector3::new(n[0], n[1], n[2])
    };
    let reach = config.max_width_m - 2.0 * config.finger_clearance_m;
    let min_d2 = config.min_contact_distance_m * config.min_contact_distance_m;
    let per_seed: Vec<Vec<(f32, u32, u32)>> = seeds
        .par_iter()
        .map(|&s| {
            let s = s as usize;
            let (Some(inst), NormalQuality::Good) = (scene.instance[s], scene.normals[s].quality) else {
                return Vec::new();
            };
            let (p, n_p) = (vec(s), normal(s));
            let mut best: Vec<(f32, u32, u32)> = Vec::new();
            let _ = scene.tree.radius_visit(&scene.points[s], reach, |j, d2| {
                let j = j as usize;
                if d2 < min_d2 || scene.instance[j] != Some(inst) || scene.normals[j].quality != NormalQuality::Good {
                    return;
                }
                if let Some(mu) = min_friction(&p, &n_p, &vec(j), &normal(j))
                    && mu <= config.max_friction
                {
                    best.push((mu, s as u32, j as u32));
                }
            });
            best.sort_by(|a, b| a.0.total_cmp(&b.0));
            best.truncate(config.pairs_per_seed);
            best
        })
        .collect();
    let mut grasps = Vec::new();
    let mut seed_scores = Vec::new();
    for pairs in per_seed {
        for (k, &(mu, s, j)) in pairs.iter().enumerate() {
            if let Some(g) = pair_grasp(&vec(s as usize), &vec(j as usize), mu, config, scene.instance[s as usize]) {
                if k == 0 {
                    seed_scores.push((s, g.score));
                }
                grasps.push(g);
            }
        }
    }
    Ok(AntipodalPlan { grasps, seed_scores })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn friction_of_hand_computed_pairs() {
        let p = Vector3::new(0.0, 0.0, 0.5);
        let q = Vector3::new(0.04, 0.0, 0.5);
        // Normals along the closing line: no friction needed.
        assert!(min_friction(&p, &-Vector3::x(), &q, &Vector3::x()).unwrap() < 1e-6);
        // One normal tilted by 30°: μ = tan 30°.
        let tilted = Vector3::new(30f32.to_radians().cos(), 30f32.to_radians().sin(), 0.0);
        let mu = min_friction(&p, &-Vector3::x(), &q, &tilted).unwrap();
        assert!((mu - 30f32.to_radians().tan()).abs() < 1e-5);
        // Normal perpendicular to the closing line: never force-closed.
        assert!(min_friction(&p, &Vector3::z(), &q, &Vector3::x()).is_none());
    }

    #[test]
    fn pair_grasp_closes_along_the_pair_and_approaches_from_the_camera() {
        let p = Vector3::new(-0.02, 0.0, 0.6);
        let q = Vector3::new(0.02, 0.0, 0.6);
        let g = pair_grasp(&p, &q, 0.0, &AntipodalConfig::default(), Some(4)).unwrap();
        assert!((g.closing_axis() - Vector3::x()).norm() < 1e-5);
        assert!((g.approach - Vector3::z()).norm() < 1e-5);
        assert!((g.width - 0.05).abs() < 1e-6);
        assert!((g.score - 1.0).abs() < 1e-6);
        assert_eq!(g.object_id, Some(4));
        // Too wide for the fingers.
        let far = Vector3::new(0.2, 0.0, 0.6);
        assert!(pair_grasp(&p, &far, 0.0, &AntipodalConfig::default(), None).is_none());
    }
}
