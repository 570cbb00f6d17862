//! Approach views on the Fibonacci sphere (GSNet `generate_grasp_views`).

use multigrasp_geometry::grasp::viewpoint_to_matrix;
use nalgebra::{Matrix3, Vector3};

/// Golden-ratio conjugate used by GSNet's view generator, `(√5 − 1) / 2`.
pub const FIBONACCI_PHI: f64 = 0.618_033_988_749_894_8;

/// `n` unit view vectors: `z_i = (2i + 1)/n − 1`, azimuth `2π·i·φ`. The approach of view `i`
/// is `−views[i]` (the gripper comes from the viewpoint towards the point).
pub fn fibonacci_views(n: usize) -> Vec<Vector3<f32>> {
    (0..n)
        .map(|i| {
            let z = (2 * i + 1) as f64 / n as f64 - 1.0;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let a = 2.0 * std::f64::consts::PI * i as f64 * FIBONACCI_PHI;
            Vector3::new((r * a.cos()) as f32, (r * a.sin()) as f32, z as f32)
        })
        .collect()
}

/// Frame of a view with zero in-plane angle (x = approach = −view), as GSNet's crop uses.
pub fn view_rotation(view: &Vector3<f32>) -> Matrix3<f32> {
    *viewpoint_to_matrix(&(-view), 0.0).matrix()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn views_are_unit_and_cover_both_hemispheres() {
        let v = fibonacci_views(300);
        assert_eq!(v.len(), 300);
        assert!(v.iter().all(|x| (x.norm() - 1.0).abs() < 1e-5));
        // GSNet's first view: z = 1/300 - 1, azimuth 0.
        assert!((v[0].z - (1.0 / 300.0 - 1.0)).abs() < 1e-6 && v[0].y.abs() < 1e-6);
        let mean: Vector3<f32> = v.iter().sum::<Vector3<f32>>() / 300.0;
        assert!(mean.norm() < 0.01);
        let r = view_rotation(&v[10]);
        assert!((r.column(0) + v[10]).norm() < 1e-5);
    }
}
