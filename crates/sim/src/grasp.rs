//! Grasp poses as the evaluator and the simulated arm receive them (SPEC §2), with the
//! graspnetAPI 17-float and suctionnetAPI 7-float rows.
use nalgebra::{Matrix3, Point3, Vector3};
use serde::{Deserialize, Serialize};

/// graspnetAPI fixed gripper height written in the 17-float row, m.
pub const GRASPNET_HEIGHT: f32 = 0.02;

/// GraspNet's `viewpoint_to_matrix(towards, angle)`: x = approach, y = [-x_y, x_x, 0]
/// normalised ([0, 1, 0] when the approach is vertical), z = x × y, then rotated about x by
/// `angle`.
pub fn approach_to_matrix(approach: &Vector3<f32>, angle: f32) -> Matrix3<f32> {
    let x = approach.normalize();
    let mut y = Vector3::new(-x.y, x.x, 0.0);
    if y.norm() < 1e-12 {
        y = Vector3::y();
    }
    let y = y.normalize();
    let z = x.cross(&y);
    let r2 = Matrix3::from_columns(&[x, y, z]);
    let (s, c) = angle.sin_cos();
    let r1 = Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c);
    r2 * r1
}

/// GraspNet's `generate_views`: `n` viewpoints on a Fibonacci sphere (unit vectors from the
/// object towards the gripper; the approach is the opposite direction).
pub fn grasp_views(n: usize) -> Vec<Vector3<f32>> {
    let phi = (5f64.sqrt() - 1.0) / 2.0;
    (0..n)
        .map(|i| {
            let z = (2.0 * i as f64 + 1.0) / n as f64 - 1.0;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let a = 2.0 * std::f64::consts::PI * i as f64 * phi;
            Vector3::new((r * a.cos()) as f32, (r * a.sin()) as f32, z as f32)
        })
        .collect()
}

/// A parallel-jaw grasp in the world (or camera) frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParallelGrasp {
    pub center: Point3<f32>,
    /// Columns: x = approach, y = closing direction, z = x × y.
    pub rotation: Matrix3<f32>,
    /// Finger opening, m.
    pub width: f32,
    /// Distance the fingertips reach past the centre along the approach, m.
    pub depth: f32,
    pub score: f32,
}

impl ParallelGrasp {
    pub fn approach(&self) -> Vector3<f32> {
        self.rotation.column(0).into()
    }
    pub fn closing(&self) -> Vector3<f32> {
        self.rotation.column(1).into()
    }

    /// Parses `[score, width, height, depth, R(9, row-major), t(3), object_id]`.
    pub fn from_graspnet_row(row: &[f32]) -> Option<(Self, i32)> {
        if row.len() != 17 || row.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let r = Matrix3::from_row_slice(&row[4..13]);
        Some((
            ParallelGrasp { center: Point3::new(row[13], row[14], row[15]), rotation: r, width: row[1], depth: row[3], score: row[0] },
            row[16] as i32,
        ))
    }

    pub fn to_graspnet_row(&self, object_id: i32) -> [f32; 17] {
        let mut row = [0.0f32; 17];
        row[0] = self.score;
        row[1] = self.width;
        row[2] = GRASPNET_HEIGHT;
        row[3] = self.depth;
        for i in 0..3 {
            for j in 0..3 {
                row[4 + 3 * i + j] = self.rotation[(i, j)];
            }
        }
        row[13..16].copy_from_slice(self.center.coords.as_slice());
        row[16] = object_id as f32;
        row
    }

    pub fn transformed(&self, iso: &nalgebra::Isometry3<f32>) -> Self {
        ParallelGrasp { center: iso * self.center, rotation: iso.rotation.to_rotation_matrix().matrix() * self.rotation, ..*self }
    }
}

/// A suction grasp: contact point and outward surface normal (the cup approaches along −n).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct VacuumGrasp {
    pub point: Point3<f32>,
    pub normal: Vector3<f32>,
    pub score: f32,
}

impl VacuumGrasp {
    /// Parses the suction export row `[score, n(3), c(3)]`.
    pub fn from_suction_row(row: &[f32]) -> Option<Self> {
        if row.len() != 7 || row.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let n = Vector3::new(row[1], row[2], row[3]);
        let n = n.try_normalize(1e-9)?;
        Some(VacuumGrasp { point: Point3::new(row[4], row[5], row[6]), normal: n, score: row[0] })
    }
    pub fn to_suction_row(&self) -> [f32; 7] {
        [self.score, self.normal.x, self.normal.y, self.normal.z, self.point.x, self.point.y, self.point.z]
    }
    pub fn transformed(&self, iso: &nalgebra::Isometry3<f32>) -> Self {
        VacuumGrasp { point: iso * self.point, normal: iso.rotation * self.normal, score: self.score }
    }
}

/// From the shared grasp type (`multigrasp_geometry::grasp`), e.g. a planner's output.
impl From<&multigrasp_geometry::grasp::ParallelGrasp> for ParallelGrasp {
    fn from(g: &multigrasp_geometry::grasp::ParallelGrasp) -> Self {
        ParallelGrasp { center: g.center, rotation: *g.rotation().matrix(), width: g.width, depth: g.depth, score: g.score }
    }
}

impl From<&multigrasp_geometry::grasp::VacuumGrasp> for VacuumGrasp {
    fn from(g: &multigrasp_geometry::grasp::VacuumGrasp) -> Self {
        VacuumGrasp { point: g.contact, normal: g.normal, score: g.score }
    }
}

impl ParallelGrasp {
    /// To the shared grasp type (approach and in-plane angle recovered from the rotation).
    pub fn to_shared(&self, object_id: Option<u32>) -> multigrasp_geometry::grasp::ParallelGrasp {
        let r = nalgebra::Rotation3::from_matrix(&self.rotation);
        multigrasp_geometry::grasp::ParallelGrasp::from_rotation(self.center, &r, self.width, self.depth, self.score, object_id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matrix_is_rotation_with_approach_x() {
        let a = Vector3::new(0.3, -0.5, -0.8).normalize();
        let r = approach_to_matrix(&a, 0.7);
        assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-5);
        assert!((r.determinant() - 1.0).abs() < 1e-5);
        assert!((r.column(0) - a).norm() < 1e-6);
        let v = approach_to_matrix(&-Vector3::z(), 0.0);
        assert!((v.column(1) - Vector3::y()).norm() < 1e-6);
    }

    #[test]
    fn graspnet_row_round_trip() {
        let g = ParallelGrasp {
            center: Point3::new(0.1, -0.2, 0.6),
            rotation: approach_to_matrix(&Vector3::new(0.0, 0.2, 1.0), 0.3),
            width: 0.05,
            depth: 0.02,
            score: 0.9,
        };
        let (h, id) = ParallelGrasp::from_graspnet_row(&g.to_graspnet_row(7)).unwrap();
        assert_eq!(id, 7);
        assert!((h.rotation - g.rotation).norm() < 1e-7 && h.center == g.center);
        let shared = g.to_shared(Some(3));
        let back = ParallelGrasp::from(&shared);
        assert!((back.rotation - g.rotation).norm() < 1e-5, "{} vs {}", back.rotation, g.rotation);
        let views = grasp_views(300);
        assert_eq!(views.len(), 300);
        assert!(views.iter().all(|v| (v.norm() - 1.0).abs() < 1e-5));
    }
}
