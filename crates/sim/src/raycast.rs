//! Ray queries against a posed scene: the table top and every object's mesh.
use crate::mesh::MeshHit;
use crate::scene::Scene;
use nalgebra::{Point3, Vector3};

/// What a ray hit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HitTarget {
    Table,
    /// Index into `Scene::objects`.
    Object(usize),
}

#[derive(Clone, Copy, Debug)]
pub struct SceneHit {
    pub toi: f32,
    /// World-frame outward unit normal.
    pub normal: Vector3<f32>,
    pub target: HitTarget,
}

/// A scene prepared for many rays (bounding spheres in world frame).
pub struct SceneRaycaster<'a> {
    scene: &'a Scene,
    spheres: Vec<(Point3<f32>, f32)>,
    table_half_extent: f32,
}

impl<'a> SceneRaycaster<'a> {
    pub fn new(scene: &'a Scene) -> Self {
        let spheres = scene.objects.iter().map(|o| (Point3::from(o.pose.translation.vector), o.model.radius * 1.001 + 1e-4)).collect();
        SceneRaycaster { scene, spheres, table_half_extent: scene.config.table_half_extent }
    }

    /// Ray against one object (index into `Scene::objects`), world frame.
    pub fn cast_object(&self, k: usize, origin: &Point3<f32>, dir: &Vector3<f32>, max_toi: f32) -> Option<MeshHit> {
        let o = &self.scene.objects[k];
        let (c, r) = self.spheres[k];
        // Ray–sphere rejection before the BVH query.
        let oc = origin - c;
        let b = oc.dot(dir);
        let disc = b * b - (oc.norm_squared() - r * r);
        if disc < 0.0 || -b - disc.sqrt() > max_toi || -b + disc.sqrt() < 0.0 {
            return None;
        }
        let inv = o.pose.inverse();
        let lo = inv * origin;
        let ld = inv.rotation * dir;
        o.model.ray.cast(&lo, &ld, max_toi).map(|h| MeshHit { normal: o.pose.rotation * h.normal, ..h })
    }

    /// Nearest hit among the table and all objects.
    pub fn cast(&self, origin: &Point3<f32>, dir: &Vector3<f32>, max_toi: f32) -> Option<SceneHit> {
        let mut best: Option<SceneHit> = None;
        if dir.z.abs() > 1e-9 {
            let t = -origin.z / dir.z;
            if t >= 0.0 && t <= max_toi {
                let p = origin + dir * t;
                if p.x.abs() <= self.table_half_extent && p.y.abs() <= self.table_half_extent {
                    let n = if dir.z < 0.0 { Vector3::z() } else { -Vector3::z() };
                    best = Some(SceneHit { toi: t, normal: n, target: HitTarget::Table });
                }
            }
        }
        for k in 0..self.scene.objects.len() {
            let limit = best.map_or(max_toi, |b| b.toi);
            if let Some(h) = self.cast_object(k, origin, dir, limit).filter(|h| best.is_none_or(|b| h.toi < b.toi)) {
                best = Some(SceneHit { toi: h.toi, normal: h.normal, target: HitTarget::Object(k) });
            }
        }
        best
    }
}
