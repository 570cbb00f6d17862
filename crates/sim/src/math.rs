//! Conversions between nalgebra (the project's public types) and glam (parry/rapier's types),
//! and small frame helpers.
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rapier3d::math::{Pose, Rotation, Vector as GVec};

pub fn to_glam(v: &Vector3<f32>) -> GVec {
    GVec::new(v.x, v.y, v.z)
}
pub fn pt_to_glam(p: &Point3<f32>) -> GVec {
    GVec::new(p.x, p.y, p.z)
}
pub fn from_glam(v: GVec) -> Vector3<f32> {
    Vector3::new(v.x, v.y, v.z)
}
pub fn pt_from_glam(v: GVec) -> Point3<f32> {
    Point3::new(v.x, v.y, v.z)
}
pub fn iso_to_pose(iso: &Isometry3<f32>) -> Pose {
    let q = iso.rotation.quaternion();
    Pose::from_parts(to_glam(&iso.translation.vector), Rotation::from_xyzw(q.i, q.j, q.k, q.w).normalize())
}
pub fn pose_to_iso(pose: &Pose) -> Isometry3<f32> {
    let r = pose.rotation;
    Isometry3::from_parts(
        Translation3::from(from_glam(pose.translation)),
        UnitQuaternion::from_quaternion(Quaternion::new(r.w, r.x, r.y, r.z)),
    )
}

/// A unit vector orthogonal to `n` (stable for any direction).
pub fn any_orthogonal(n: &Vector3<f32>) -> Vector3<f32> {
    let helper = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    n.cross(&helper).normalize()
}
