//! The support plane (table or bin floor) found by RANSAC and refined by least squares, so
//! that object points are those standing above it.

use multigrasp_geometry::Point;
use multigrasp_geometry::nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupportPlaneConfig {
    /// A point within this distance of the plane is an inlier, metres.
    pub inlier_distance_m: f32,
    pub iterations: usize,
    /// The best plane must hold at least this share of the points to count as the support.
    pub min_inlier_fraction: f32,
    pub seed: u64,
}

impl Default for SupportPlaneConfig {
    fn default() -> Self {
        SupportPlaneConfig {
            inlier_distance_m: 0.006,
            iterations: 200,
            min_inlier_fraction: 0.15,
            seed: 0,
        }
    }
}

/// The plane `normal · p + offset = 0`, with `normal` pointing towards the camera origin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    pub normal: Vector3<f32>,
    pub offset: f32,
}

impl Plane {
    /// Signed distance, positive on the camera's side.
    pub fn distance(&self, p: &Point) -> f32 {
        self.normal.x * p[0] + self.normal.y * p[1] + self.normal.z * p[2] + self.offset
    }

    fn through(a: &Point, b: &Point, c: &Point) -> Option<Plane> {
        let u = Vector3::new(b[0] - a[0], b[1] - a[1], b[2] - a[2]);
        let v = Vector3::new(c[0] - a[0], c[1] - a[1], c[2] - a[2]);
        let n = u.cross(&v);
        let norm = n.norm();
        if norm < 1e-9 {
            return None;
        }
        Some(Plane::oriented(n / norm, &Vector3::new(a[0], a[1], a[2])))
    }

    /// A plane through `on` with normal `n`, flipped to face the camera at the origin.
    fn oriented(n: Vector3<f32>, on: &Vector3<f32>) -> Plane {
        let offset = -n.dot(on);
        // Camera at the origin: distance of the origin is `offset`; it must be positive.
        if offset < 0.0 { Plane { normal: -n, offset: -offset } } else { Plane { normal: n, offset } }
    }
}

/// The dominant plane, or `None` when no plane holds enough of the points.
pub fn find_support_plane(points: &[Point], config: &SupportPlaneConfig) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let n = points.len();
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..config.iterations {
        let (i, j, k) = (rng.random_range(0..n), rng.random_range(0..n), rng.random_range(0..n));
        let Some(plane) = Plane::through(&points[i], &points[j], &points[k]) else {
            continue;
        };
        let inliers = points
            .iter()
            .filter(|p| plane.distance(p).abs() < config.inlier_distance_m)
            .count();
        if best.is_none_or(|(b, _)| inliers > b) {
            best = Some((inliers, plane));
        }
    }
    let (count, plane) = best?;
    if (count as f32) < config.min_inlier_fraction * n as f32 {
        return None;
    }
    Some(refine(points, &plane, config.inlier_distance_m).unwrap_or(plane))
}

/// Least-squares plane of the inliers (smallest eigenvector of their covariance).
fn refine(points: &[Point], plane: &Plane, tol: f32) -> Option<Plane> {
    let inliers: Vec<Vector3<f64>> = points
        .iter()
        .filter(|p| plane.distance(p).abs() < tol)
        .map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64))
        .collect();
    if inliers.len() < 3 {
        return None;
    }
    let mean = inliers.iter().sum::<Vector3<f64>>() / inliers.len() as f64;
    let mut cov = Matrix3::<f64>::zeros();
    for p in &inliers {
        let d = p - mean;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov);
    let (imin, _) = eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1))?;
    let n = eig.eigenvectors.column(imin).into_owned().cast::<f32>();
    Some(Plane::oriented(n.normalize(), &mean.cast::<f32>()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_a_tilted_table_under_clutter() {
        // Table z = 0.7 + 0.1 x (camera looks along +z), 60 % of points; a box above it.
        let mut pts = Vec::new();
        for i in 0..60 {
            for j in 0..60 {
                let (x, y) = (-0.15 + i as f32 * 0.005, -0.15 + j as f32 * 0.005);
                pts.push([x, y, 0.7 + 0.1 * x]);
            }
        }
        for i in 0..40 {
            for j in 0..40 {
                pts.push([i as f32 * 0.002, j as f32 * 0.002, 0.62]);
            }
        }
        let plane = find_support_plane(&pts, &SupportPlaneConfig::default()).unwrap();
        let expected = Vector3::new(0.1, 0.0, -1.0).normalize();
        assert!(plane.normal.dot(&expected) > 0.999, "{:?}", plane.normal);
        // The box is 8 cm above the table at x = 0 and on the camera side.
        assert!((plane.distance(&[0.0, 0.0, 0.62]) - 0.08 * expected.z.abs()).abs() < 2e-3);
        assert!(plane.distance(&[0.0, 0.0, 0.0]) > 0.0);
    }

    #[test]
    fn no_dominant_plane_in_a_sphere() {
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                let (t, p) = (i as f32 / 40.0 * std::f32::consts::PI, j as f32 / 40.0 * std::f32::consts::TAU);
                pts.push([0.05 * t.sin() * p.cos(), 0.05 * t.sin() * p.sin(), 0.6 + 0.05 * t.cos()]);
            }
        }
        let config = SupportPlaneConfig { inlier_distance_m: 0.002, ..Default::default() };
        assert!(find_support_plane(&pts, &config).is_none());
    }
}
