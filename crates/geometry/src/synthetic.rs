//! Synthetic tabletop scenes with analytic normals: the shared ground truth of accuracy
//! tests, benchmarks and the Open3D comparison (`scripts/compare_open3d.py`).
//!
//! The camera sits at the origin looking along +z; a table plane 0.6 m away carries spheres,
//! lying cylinders and boxes. Points are spread over the camera-facing surfaces in proportion
//! to area and displaced along the true normal by Gaussian noise (depth-sensor-like).

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::Point;
use crate::error::{GeometryError, Result};

/// A sampled scene: points and the analytic unit normal at each (towards the camera).
#[derive(Debug, Clone, PartialEq)]
pub struct SyntheticScene {
    pub points: Vec<Point>,
    pub normals: Vec<Point>,
}

/// Distance of the table from the camera, metres.
const TABLE_Z_M: f64 = 0.6;
/// Half extent of the visible table patch, metres.
const TABLE_HALF_M: f64 = 0.2;

enum Shape {
    /// Camera-facing cap of a sphere (centre, radius).
    Sphere(Vector3<f64>, f64),
    /// Cylinder lying along y (centre of its axis, radius, half length); visible half.
    Cylinder(Vector3<f64>, f64, f64),
    /// Box top face (centre of the face, half extents x, y).
    BoxTop(Vector3<f64>, f64, f64),
}

fn shapes() -> Vec<Shape> {
    let on_table = |x: f64, y: f64, h: f64| Vector3::new(x, y, TABLE_Z_M - h);
    vec![
        Shape::Sphere(on_table(-0.1, -0.08, 0.04), 0.04),
        Shape::Sphere(on_table(0.08, 0.1, 0.03), 0.03),
        Shape::Cylinder(on_table(0.1, -0.08, 0.035), 0.035, 0.06),
        Shape::Cylinder(on_table(-0.08, 0.1, 0.025), 0.025, 0.05),
        Shape::BoxTop(on_table(0.0, 0.0, 0.05), 0.04, 0.03),
    ]
}

/// Samples `num_points` points with normal noise of standard deviation `noise_m`.
pub fn tabletop_scene(num_points: usize, noise_m: f64, seed: u64) -> Result<SyntheticScene> {
    if !(noise_m.is_finite() && noise_m >= 0.0) {
        return Err(GeometryError::InvalidParameter { name: "noise_m", value: noise_m, reason: "must be finite and ≥ 0" });
    }
    let gauss = Normal::new(0.0, noise_m).map_err(|_| GeometryError::InvalidParameter {
        name: "noise_m",
        value: noise_m,
        reason: "not a valid standard deviation",
    })?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let shapes = shapes();
    // Area weights: table, then each shape's visible area.
    let area = |s: &Shape| match s {
        Shape::Sphere(_, r) => std::f64::consts::PI * r * r,
        Shape::Cylinder(_, r, h) => std::f64::consts::PI * r * 2.0 * h,
        Shape::BoxTop(_, a, b) => 4.0 * a * b,
    };
    let mut weights = vec![4.0 * TABLE_HALF_M * TABLE_HALF_M];
    weights.extend(shapes.iter().map(area));
    let total: f64 = weights.iter().sum();

    let mut scene = SyntheticScene { points: Vec::with_capacity(num_points), normals: Vec::with_capacity(num_points) };
    while scene.points.len() < num_points {
        let mut pick = rng.random::<f64>() * total;
        let mut which = 0;
        while which + 1 < weights.len() && pick >= weights[which] {
            pick -= weights[which];
            which += 1;
        }
        let sample = if which == 0 {
            let p = Vector3::new(rng.random_range(-TABLE_HALF_M..TABLE_HALF_M), rng.random_range(-TABLE_HALF_M..TABLE_HALF_M), TABLE_Z_M);
            // Skip table points hidden under the objects' footprints (rough occlusion).
            if shapes.iter().any(|s| covers(s, &p)) { None } else { Some((p, -Vector3::z())) }
        } else {
            surface_sample(&shapes[which - 1], &mut rng)
        };
        if let Some((p, n)) = sample {
            let q = p + n * gauss.sample(&mut rng);
            scene.points.push([q.x as f32, q.y as f32, q.z as f32]);
            scene.normals.push([n.x as f32, n.y as f32, n.z as f32]);
        }
    }
    Ok(scene)
}

fn covers(s: &Shape, p: &Vector3<f64>) -> bool {
    match s {
        Shape::Sphere(c, r) => (p.x - c.x).hypot(p.y - c.y) < *r,
        Shape::Cylinder(c, r, h) => (p.x - c.x).abs() < *r && (p.y - c.y).abs() < *h,
        Shape::BoxTop(c, a, b) => (p.x - c.x).abs() < *a && (p.y - c.y).abs() < *b,
    }
}

fn surface_sample(s: &Shape, rng: &mut ChaCha8Rng) -> Option<(Vector3<f64>, Vector3<f64>)> {
    match s {
        Shape::Sphere(c, r) => {
            // Uniform on the sphere, keeping the cap that faces the camera.
            let d: Vector3<f64> = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            let len = d.norm();
            if !(0.05..=1.0).contains(&len) {
                return None;
            }
            let n = d / len;
            let p = c + n * *r;
            (n.dot(&(Point3::origin().coords - p)) > 0.0).then_some((p, n))
        }
        Shape::Cylinder(c, r, h) => {
            let theta: f64 = rng.random_range(-std::f64::consts::FRAC_PI_2..std::f64::consts::FRAC_PI_2);
            let n = Vector3::new(theta.sin(), 0.0, -theta.cos());
            let p = c + n * *r + Vector3::new(0.0, rng.random_range(-*h..*h), 0.0);
            (n.dot(&(-p)) > 0.0).then_some((p, n))
        }
        Shape::BoxTop(c, a, b) => Some((c + Vector3::new(rng.random_range(-*a..*a), rng.random_range(-*b..*b), 0.0), -Vector3::z())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_unit_normals_facing_the_camera() {
        let a = tabletop_scene(2000, 0.0005, 1).unwrap();
        assert_eq!(a, tabletop_scene(2000, 0.0005, 1).unwrap());
        assert_eq!(a.points.len(), 2000);
        for (p, n) in a.points.iter().zip(&a.normals) {
            let len: f32 = n.iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!((len - 1.0).abs() < 1e-5);
            assert!(p.iter().zip(n).map(|(p, n)| -p * n).sum::<f32>() > 0.0);
        }
        assert!(tabletop_scene(10, -1.0, 1).is_err());
    }
}
