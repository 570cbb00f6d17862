//! Grasp representations of SPEC §2, shared by the planners, the simulated world, the
//! evaluator and the robot-cell client.
//!
//! Frames: a grasp is expressed in the frame of the cloud it was planned on (the camera
//! frame unless a caller transforms it). Units are metres and radians.
//!
//! The rotation follows graspnetAPI's `viewpoint_to_matrix(towards, angle)`: its x axis is
//! the approach direction (the way the gripper moves into the object), its y axis is the
//! closing direction of the fingers, z = x × y.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Height of the parallel gripper's fingers (graspnetAPI's fixed `height`), metres.
pub const PARALLEL_GRASP_HEIGHT: f32 = 0.02;
/// Largest finger opening of the parallel gripper (GSNet's `GRASP_MAX_WIDTH`), metres.
pub const PARALLEL_MAX_WIDTH: f32 = 0.1;
/// Length of a graspnetAPI grasp-array row.
pub const GRASPNET_ROW_LEN: usize = 17;
/// Length of a suctionnetAPI suction row: `[score, n(3), c(3)]`.
pub const SUCTION_ROW_LEN: usize = 7;
/// Object id written into export rows for a grasp not assigned to any object.
pub const NO_OBJECT_ID: f32 = -1.0;

/// The two end-effectors on the tool changer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum GripperKind {
    Parallel,
    Vacuum,
}

impl GripperKind {
    pub const ALL: [GripperKind; 2] = [GripperKind::Parallel, GripperKind::Vacuum];

    pub fn name(self) -> &'static str {
        match self {
            GripperKind::Parallel => "parallel",
            GripperKind::Vacuum => "vacuum",
        }
    }
}

impl std::fmt::Display for GripperKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// graspnetAPI's `viewpoint_to_matrix`: x = `towards` (normalised),
/// y = [-x_y, x_x, 0] normalised (or [0, 1, 0] when `towards` is vertical), z = x × y,
/// then a rotation by `angle` about x.
pub fn viewpoint_to_matrix(towards: &Vector3<f32>, angle: f32) -> Rotation3<f32> {
    let (r2, _) = view_frame(towards);
    let (s, c) = angle.sin_cos();
    let r1 = Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c);
    Rotation3::from_matrix_unchecked(r2 * r1)
}

/// Golden-ratio conjugate used by GSNet's view generator, `(√5 − 1) / 2`.
pub const FIBONACCI_PHI: f64 = 0.618_033_988_749_894_8;

/// GSNet's `generate_grasp_views`: `n` unit view vectors on a Fibonacci sphere,
/// `z_i = (2i + 1)/n − 1`, azimuth `2π·i·φ`. The approach of view `i` is `−views[i]` (the
/// gripper comes from the viewpoint towards the point).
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

/// The in-plane-angle-free frame of a view direction, and whether the vertical fallback was used.
fn view_frame(towards: &Vector3<f32>) -> (Matrix3<f32>, bool) {
    let x = towards.normalize();
    let y_raw = Vector3::new(-x.y, x.x, 0.0);
    let (y, vertical) = if y_raw.norm() == 0.0 { (Vector3::y(), true) } else { (y_raw.normalize(), false) };
    let z = x.cross(&y);
    (Matrix3::from_columns(&[x, y, z]), vertical)
}

/// A parallel-jaw grasp `G_p = [c_p, v, a, w, d, s_p]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParallelGrasp {
    /// Grasp point on the object surface (graspnetAPI translation), metres.
    pub center: Point3<f32>,
    /// Unit approach direction, from the gripper towards the object (`-v` of the viewpoint).
    pub approach: Vector3<f32>,
    /// In-plane rotation about the approach axis, radians.
    pub angle: f32,
    /// Finger opening, metres, in [0, PARALLEL_MAX_WIDTH].
    pub width: f32,
    /// Distance from the grasp point to the gripper frame origin along the approach, metres.
    pub depth: f32,
    /// Quality score, larger is better.
    pub score: f32,
    /// Object instance the grasp belongs to, when known.
    pub object_id: Option<u32>,
}

impl ParallelGrasp {
    /// Rotation whose x axis is the approach and y axis the closing direction.
    pub fn rotation(&self) -> Rotation3<f32> {
        viewpoint_to_matrix(&self.approach, self.angle)
    }

    pub fn quaternion(&self) -> UnitQuaternion<f32> {
        UnitQuaternion::from_rotation_matrix(&self.rotation())
    }

    /// Direction in which the fingers close (the rotation's y axis).
    pub fn closing_axis(&self) -> Vector3<f32> {
        self.rotation().matrix().column(1).into_owned()
    }

    pub fn pose(&self) -> Isometry3<f32> {
        Isometry3::from_parts(Translation3::from(self.center.coords), self.quaternion())
    }

    /// Builds a grasp from a rotation matrix in graspnetAPI's convention, recovering the
    /// approach (x axis) and the in-plane angle.
    pub fn from_rotation(
        center: Point3<f32>,
        rotation: &Rotation3<f32>,
        width: f32,
        depth: f32,
        score: f32,
        object_id: Option<u32>,
    ) -> Self {
        let approach = rotation.matrix().column(0).into_owned();
        let (r2, _) = view_frame(&approach);
        let r1 = r2.transpose() * rotation.matrix();
        let angle = r1[(2, 1)].atan2(r1[(1, 1)]);
        ParallelGrasp { center, approach: approach.normalize(), angle, width, depth, score, object_id }
    }

    /// The same physical grasp expressed in another frame (`to_frame` maps this grasp's
    /// frame into the target frame, e.g. camera → robot base).
    pub fn transformed(&self, to_frame: &Isometry3<f32>) -> Self {
        let rotation = to_frame.rotation.to_rotation_matrix() * self.rotation();
        ParallelGrasp::from_rotation(to_frame * self.center, &rotation, self.width, self.depth, self.score, self.object_id)
    }

    /// graspnetAPI row `[score, width, height, depth, R(9, row-major), t(3), object_id]`.
    pub fn to_graspnet_row(&self) -> [f32; GRASPNET_ROW_LEN] {
        let r = self.rotation();
        let m = r.matrix();
        let mut row = [0.0; GRASPNET_ROW_LEN];
        row[0] = self.score;
        row[1] = self.width;
        row[2] = PARALLEL_GRASP_HEIGHT;
        row[3] = self.depth;
        for i in 0..3 {
            for j in 0..3 {
                row[4 + 3 * i + j] = m[(i, j)];
            }
        }
        row[13] = self.center.x;
        row[14] = self.center.y;
        row[15] = self.center.z;
        row[16] = self.object_id.map_or(NO_OBJECT_ID, |id| id as f32);
        row
    }

    /// Reads a graspnetAPI row (the rotation is re-orthonormalised, since exported files
    /// carry float noise).
    pub fn from_graspnet_row(row: &[f32; GRASPNET_ROW_LEN]) -> Self {
        let m = Matrix3::new(row[4], row[5], row[6], row[7], row[8], row[9], row[10], row[11], row[12]);
        let rotation = Rotation3::from_matrix(&m);
        let object_id = (row[16] >= 0.0).then_some(row[16] as u32);
        ParallelGrasp::from_rotation(Point3::new(row[13], row[14], row[15]), &rotation, row[1], row[3], row[0], object_id)
    }
}

/// A vacuum (suction) grasp `G_v = [c_v, n, s_v]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct VacuumGrasp {
    /// Contact point of the suction cup, metres.
    pub contact: Point3<f32>,
    /// Unit surface normal, pointing out of the surface (towards the camera).
    pub normal: Vector3<f32>,
    /// Quality score, larger is better.
    pub score: f32,
    /// Object instance the grasp belongs to, when known.
    pub object_id: Option<u32>,
}

impl VacuumGrasp {
    /// The cup moves against the normal.
    pub fn approach(&self) -> Vector3<f32> {
        -self.normal
    }

    /// Tool rotation in the same convention as parallel grasps: x axis = approach.
    pub fn rotation(&self) -> Rotation3<f32> {
        viewpoint_to_matrix(&self.approach(), 0.0)
    }

    /// The cup frame of `gripper::CupGeometry` (z along the normal, towards the camera),
    /// the cup being symmetric about it; `None` for a normal that is zero or not finite.
    pub fn cup_rotation(&self) -> Option<Rotation3<f32>> {
        let n = self.normal.normalize();
        if !n.iter().all(|v| v.is_finite()) {
            return None;
        }
        // rotation_between has no answer only for the opposite direction: a half turn.
        Some(
            Rotation3::rotation_between(&Vector3::z(), &n)
                .unwrap_or_else(|| Rotation3::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI)),
        )
    }

    pub fn quaternion(&self) -> UnitQuaternion<f32> {
        UnitQuaternion::from_rotation_matrix(&self.rotation())
    }

    pub fn pose(&self) -> Isometry3<f32> {
        Isometry3::from_parts(Translation3::from(self.contact.coords), self.quaternion())
    }

    pub fn transformed(&self, to_frame: &Isometry3<f32>) -> Self {
        VacuumGrasp { contact: to_frame * self.contact, normal: to_frame.rotation * self.normal, ..*self }
    }

    /// suctionnetAPI row `[score, n(3), c(3)]`.
    pub fn to_suction_row(&self) -> [f32; SUCTION_ROW_LEN] {
        [self.score, self.normal.x, self.normal.y, self.normal.z, self.contact.x, self.contact.y, self.contact.z]
    }

    pub fn from_suction_row(row: &[f32; SUCTION_ROW_LEN]) -> Self {
        let normal = Vector3::new(row[1], row[2], row[3]);
        let norm = normal.norm();
        VacuumGrasp {
            contact: Point3::new(row[4], row[5], row[6]),
            normal: if norm > 0.0 { normal / norm } else { Vector3::z() },
            score: row[0],
            object_id: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::FRAC_PI_2;

    fn assert_close(a: &Matrix3<f32>, b: &Matrix3<f32>) {
        assert!((a - b).abs().max() < 1e-5, "{a} != {b}");
    }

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

    #[test]
    fn approach_along_x_gives_identity_at_zero_angle() {
        let r = viewpoint_to_matrix(&Vector3::x(), 0.0);
        assert_close(r.matrix(), &Matrix3::identity());
    }

    #[test]
    fn hand_computed_downward_approach() {
        // Approach along -z is vertical: y falls back to [0, 1, 0], z = x × y = [1, 0, 0].
        let r = viewpoint_to_matrix(&Vector3::new(0.0, 0.0, -1.0), 0.0);
        let expected = Matrix3::from_columns(&[Vector3::new(0.0, 0.0, -1.0), Vector3::new(0.0, 1.0, 0.0), Vector3::new(1.0, 0.0, 0.0)]);
        assert_close(r.matrix(), &expected);
        // Rotating by 90° about x maps y onto z.
        let r90 = viewpoint_to_matrix(&Vector3::new(0.0, 0.0, -1.0), FRAC_PI_2);
        let y = r90.matrix().column(1).into_owned();
        assert!((y - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-5);
    }

    #[test]
    fn rotation_is_proper_and_angle_round_trips() {
        for (i, towards) in [Vector3::new(0.3, -0.2, -0.9), Vector3::new(-1.0, 0.5, 0.1), Vector3::new(0.0, 0.0, 1.0)].iter().enumerate() {
            let angle = -1.2 + i as f32;
            let g = ParallelGrasp {
                center: Point3::new(0.1, 0.2, 0.5),
                approach: towards.normalize(),
                angle,
                width: 0.05,
                depth: 0.02,
                score: 0.7,
                object_id: Some(3),
            };
            let m = *g.rotation().matrix();
            assert_close(&(m.transpose() * m), &Matrix3::identity());
            assert!((m.determinant() - 1.0).abs() < 1e-5);
            let back = ParallelGrasp::from_rotation(g.center, &g.rotation(), 0.05, 0.02, 0.7, Some(3));
            assert_close(back.rotation().matrix(), &m);
            let row = g.to_graspnet_row();
            let parsed = ParallelGrasp::from_graspnet_row(&row);
            assert_close(parsed.rotation().matrix(), &m);
            assert_eq!(parsed.object_id, Some(3));
        }
    }

    #[test]
    fn graspnet_row_layout() {
        let g = ParallelGrasp {
            center: Point3::new(1.0, 2.0, 3.0),
            approach: Vector3::x(),
            angle: 0.0,
            width: 0.04,
            depth: 0.03,
            score: 0.9,
            object_id: None,
        };
        let row = g.to_graspnet_row();
        assert_eq!(&row[..4], &[0.9, 0.04, PARALLEL_GRASP_HEIGHT, 0.03]);
        assert_eq!(&row[4..13], &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        assert_eq!(&row[13..16], &[1.0, 2.0, 3.0]);
        assert_eq!(row[16], NO_OBJECT_ID);
    }

    #[test]
    fn transform_moves_center_and_rotates_frame() {
        let g = ParallelGrasp {
            center: Point3::new(0.0, 0.0, 0.5),
            approach: Vector3::new(0.0, 0.0, 1.0),
            angle: 0.4,
            width: 0.05,
            depth: 0.02,
            score: 1.0,
            object_id: None,
        };
        let iso = Isometry3::new(Vector3::new(0.1, 0.0, 0.8), Vector3::new(std::f32::consts::PI, 0.0, 0.0));
        let t = g.transformed(&iso);
        assert!((t.center - Point3::new(0.1, 0.0, 0.3)).norm() < 1e-5);
        let expected = iso.rotation.to_rotation_matrix() * g.rotation();
        assert_close(t.rotation().matrix(), expected.matrix());
    }

    #[test]
    fn suction_row_round_trip() {
        let v = VacuumGrasp { contact: Point3::new(0.1, -0.2, 0.6), normal: Vector3::new(0.0, 0.6, -0.8), score: 0.5, object_id: None };
        let row = v.to_suction_row();
        assert_eq!(row, [0.5, 0.0, 0.6, -0.8, 0.1, -0.2, 0.6]);
        assert_eq!(VacuumGrasp::from_suction_row(&row), v);
        let x = v.rotation().matrix().column(0).into_owned();
        assert!((x + v.normal).norm() < 1e-6);
    }
}
