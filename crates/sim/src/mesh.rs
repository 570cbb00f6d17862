//! Triangle meshes: procedural builders, surface sampling, mass properties, ray casting.
use crate::math::{from_glam, pt_from_glam, pt_to_glam, to_glam};
use nalgebra::{Point3, Vector3};
use rand::Rng;
use rapier3d::parry::query::{Ray, RayCast};
use rapier3d::parry::shape::TriMesh as ParryTriMesh;
use serde::{Deserialize, Serialize};
use std::f32::consts::TAU;

/// A closed (or union-of-closed) triangle mesh in its object frame, metres.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Mesh {
    pub vertices: Vec<Point3<f32>>,
    pub triangles: Vec<[u32; 3]>,
}

/// Ray query of one object: (origin, unit direction, max distance) → first hit.
pub type RayCastFn<'a> = dyn Fn(&Point3<f32>, &Vector3<f32>, f32) -> Option<MeshHit> + 'a;

/// A ray hit on a mesh: distance along the (unit) ray and the surface normal facing the ray.
#[derive(Clone, Copy, Debug)]
pub struct MeshHit {
    pub toi: f32,
    /// Outward unit normal of the hit triangle (meshes are wound counter-clockwise outward).
    pub normal: Vector3<f32>,
    /// False when the ray hit a triangle from behind, i.e. the ray started inside the object.
    pub front_facing: bool,
}

impl Mesh {
    pub fn append(&mut self, other: &Mesh) {
        let base = self.vertices.len() as u32;
        self.vertices.extend_from_slice(&other.vertices);
        self.triangles.extend(other.triangles.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
    }

    pub fn translated(mut self, t: Vector3<f32>) -> Mesh {
        for v in &mut self.vertices {
            *v += t;
        }
        self
    }

    /// Axis-aligned box with half extents `h`, centred at the origin.
    pub fn cuboid(h: Vector3<f32>) -> Mesh {
        let mut vertices = Vec::with_capacity(8);
        for i in 0..8u32 {
            let sx = if i & 1 == 0 { -h.x } else { h.x };
            let sy = if i & 2 == 0 { -h.y } else { h.y };
            let sz = if i & 4 == 0 { -h.z } else { h.z };
            vertices.push(Point3::new(sx, sy, sz));
        }
        // Outward counter-clockwise faces.
        let triangles = vec![
            [0, 2, 1],
            [1, 2, 3], // -z
            [4, 5, 6],
            [5, 7, 6], // +z
            [0, 1, 4],
            [1, 5, 4], // -y
            [2, 6, 3],
            [3, 6, 7], // +y
            [0, 4, 2],
            [2, 4, 6], // -x
            [1, 3, 5],
            [3, 7, 5], // +x
        ];
        Mesh { vertices, triangles }
    }

    /// Surface of revolution about the z axis of a profile of (radius, z) points. A closed
    /// profile (`closed = true`, e.g. a torus cross-section) is joined end to start; points on
    /// the axis (radius 0) collapse into a single vertex.
    pub fn revolve(profile: &[(f32, f32)], segments: usize, closed: bool) -> Mesh {
        let segments = segments.max(3);
        let mut vertices = Vec::new();
        // Per profile point: index of its first vertex and whether it is on the axis.
        let mut rings: Vec<(u32, bool)> = Vec::with_capacity(profile.len());
        for &(r, z) in profile {
            let start = vertices.len() as u32;
            if r <= 1e-7 {
                vertices.push(Point3::new(0.0, 0.0, z));
                rings.push((start, true));
            } else {
                for s in 0..segments {
                    let a = TAU * s as f32 / segments as f32;
                    vertices.push(Point3::new(r * a.cos(), r * a.sin(), z));
                }
                rings.push((start, false));
            }
        }
        Mesh { vertices, triangles: stitch_rings(&rings, segments, closed) }
    }

    /// Surface through rings stacked bottom to top, each a single point (a pole, closing the
    /// surface there) or a loop of `n` points counter-clockwise seen from above (every loop has
    /// the same `n`). Triangulated as `revolve` is, so a star-shaped loop or a revolved one
    /// gives a closed, outward-wound surface.
    pub fn loft(rings: &[Ring]) -> Mesh {
        let n = rings.iter().find_map(|r| if let Ring::Loop(p) = r { Some(p.len()) } else { None }).unwrap_or(0);
        let mut vertices = Vec::new();
        let mut starts: Vec<(u32, bool)> = Vec::with_capacity(rings.len());
        for ring in rings {
            let start = vertices.len() as u32;
            match ring {
                Ring::Pole(p) => {
                    vertices.push(*p);
                    starts.push((start, true));
                }
                Ring::Loop(points) => {
                    debug_assert_eq!(points.len(), n, "every loop of a loft has the same length");
                    vertices.extend_from_slice(points);
                    starts.push((start, false));
                }
            }
        }
        Mesh { vertices, triangles: stitch_rings(&starts, n, false) }
    }

    /// True when every edge is shared by exactly two triangles that traverse it in opposite
    /// directions (closed, consistently oriented, no T-junctions).
    pub fn is_closed(&self) -> bool {
        let mut directed = std::collections::HashMap::<(u32, u32), u32>::new();
        for t in &self.triangles {
            for k in 0..3 {
                *directed.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
            }
        }
        directed.iter().all(|(&(a, b), &n)| a != b && n == 1 && directed.get(&(b, a)) == Some(&1))
    }

    /// Convex hull of points (parry's quickhull).
    pub fn convex_hull(points: &[Point3<f32>]) -> Mesh {
        let pts: Vec<_> = points.iter().map(pt_to_glam).collect();
        let (v, t) = rapier3d::parry::transformation::convex_hull(&pts);
        Mesh { vertices: v.into_iter().map(pt_from_glam).collect(), triangles: t }
    }

    fn tri(&self, t: &[u32; 3]) -> [Point3<f32>; 3] {
        [self.vertices[t[0] as usize], self.vertices[t[1] as usize], self.vertices[t[2] as usize]]
    }

    pub fn area(&self) -> f32 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = self.tri(t);
                0.5 * (b - a).cross(&(c - a)).norm()
            })
            .sum()
    }

    /// Signed volume and centroid by the divergence theorem (exact for closed, consistently
    /// oriented meshes).
    pub fn volume_and_centroid(&self) -> (f32, Point3<f32>) {
        let mut vol = 0.0f64;
        let mut c = Vector3::<f64>::zeros();
        for t in &self.triangles {
            let [a, b, cc] = self.tri(t);
            let (a, b, cc) = (a.coords.cast::<f64>(), b.coords.cast::<f64>(), cc.coords.cast::<f64>());
            let v = a.dot(&b.cross(&cc)) / 6.0;
            vol += v;
            c += (a + b + cc) * (v / 4.0);
        }
        if vol.abs() < 1e-15 {
            return (0.0, Point3::origin());
        }
        (vol as f32, Point3::from((c / vol).cast::<f32>()))
    }

    /// Area-weighted uniform samples on the surface with their geometric normals.
    pub fn sample_surface<R: Rng>(&self, n: usize, rng: &mut R) -> Vec<(Point3<f32>, Vector3<f32>)> {
        let mut cdf = Vec::with_capacity(self.triangles.len());
        let mut acc = 0.0f32;
        for t in &self.triangles {
            let [a, b, c] = self.tri(t);
            acc += 0.5 * (b - a).cross(&(c - a)).norm();
            cdf.push(acc);
        }
        if acc <= 0.0 {
            return Vec::new();
        }
        (0..n)
            .map(|_| {
                let x = rng.random::<f32>() * acc;
                let i = cdf.partition_point(|&c| c < x).min(cdf.len() - 1);
                let [a, b, c] = self.tri(&self.triangles[i]);
                let (mut u, mut v) = (rng.random::<f32>(), rng.random::<f32>());
                if u + v > 1.0 {
                    u = 1.0 - u;
                    v = 1.0 - v;
                }
                let p = a + (b - a) * u + (c - a) * v;
                let nrm = (b - a).cross(&(c - a)).normalize();
                (p, nrm)
            })
            .collect()
    }

    pub fn to_parry(&self) -> Option<ParryTriMesh> {
        let v: Vec<_> = self.vertices.iter().map(pt_to_glam).collect();
        ParryTriMesh::new(v, self.triangles.clone()).ok()
    }
}

/// Triangles between consecutive rings, each given by its first vertex and whether it is a
/// single point (a pole) rather than `segments` points; `closed` joins the last ring to the
/// first. Rings run bottom to top on the outside, loops counter-clockwise seen from above,
/// so (a0, a1, b1) faces outwards.
fn stitch_rings(rings: &[(u32, bool)], segments: usize, closed: bool) -> Vec<[u32; 3]> {
    let idx = |ring: (u32, bool), s: usize| -> u32 { if ring.1 { ring.0 } else { ring.0 + (s % segments) as u32 } };
    let mut triangles = Vec::new();
    let n = rings.len();
    let pairs = if closed { n } else { n.saturating_sub(1) };
    for i in 0..pairs {
        let (a, b) = (rings[i], rings[(i + 1) % n]);
        for s in 0..segments {
            let (a0, a1, b0, b1) = (idx(a, s), idx(a, s + 1), idx(b, s), idx(b, s + 1));
            if a0 != a1 {
                triangles.push([a0, a1, b1]);
            }
            if b0 != b1 {
                triangles.push([a0, b1, b0]);
            }
        }
    }
    triangles
}

/// One ring of `Mesh::loft`.
#[derive(Clone, Debug)]
pub enum Ring {
    Pole(Point3<f32>),
    Loop(Vec<Point3<f32>>),
}

/// A mesh prepared for ray queries (parry BVH), shared by camera, grasp physics and labels.
pub struct RayMesh {
    shape: ParryTriMesh,
    outward: Vec<Vector3<f32>>,
}

impl std::fmt::Debug for RayMesh {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RayMesh").field("triangles", &self.shape.indices().len()).finish()
    }
}

impl RayMesh {
    pub fn new(mesh: &Mesh) -> Option<Self> {
        let outward = mesh
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = mesh.tri(t);
                (b - a).cross(&(c - a)).try_normalize(1e-20).unwrap_or_else(Vector3::z)
            })
            .collect();
        mesh.to_parry().map(|shape| RayMesh { shape, outward })
    }

    /// First hit of a ray in the mesh frame (`dir` unit), with the hit triangle's outward
    /// normal.
    pub fn cast(&self, origin: &Point3<f32>, dir: &Vector3<f32>, max_toi: f32) -> Option<MeshHit> {
        let ray = Ray::new(pt_to_glam(origin), to_glam(dir));
        self.shape.cast_local_ray_and_get_normal(&ray, max_toi, false).map(|hit| {
            let n = self.outward.get(hit.subshape as usize).copied().unwrap_or_else(|| {
                let n = from_glam(hit.normal);
                if n.dot(dir) > 0.0 { -n } else { n }
            });
            MeshHit { toi: hit.time_of_impact, normal: n, front_facing: n.dot(dir) < 0.0 }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cuboid_volume_area_centroid() {
        let m = Mesh::cuboid(Vector3::new(0.1, 0.05, 0.02));
        let (v, c) = m.volume_and_centroid();
        assert!((v - 0.2 * 0.1 * 0.04).abs() < 1e-7, "{v}");
        assert!(c.coords.norm() < 1e-6);
        let a = 2.0 * (0.2 * 0.1 + 0.2 * 0.04 + 0.1 * 0.04);
        assert!((m.area() - a).abs() < 1e-6);
    }

    #[test]
    fn revolved_cylinder_volume_is_outward() {
        let r = 0.03;
        let h = 0.1;
        let m = Mesh::revolve(&[(0.0, -h / 2.0), (r, -h / 2.0), (r, h / 2.0), (0.0, h / 2.0)], 64, false);
        let (v, _) = m.volume_and_centroid();
        let exact = std::f32::consts::PI * r * r * h;
        assert!(v > 0.0 && (v - exact).abs() / exact < 0.01, "{v} vs {exact}");
    }

    #[test]
    fn loft_of_a_square_prism_is_closed_with_the_prism_volume() {
        let square = |z: f32| {
            Ring::Loop(vec![Point3::new(-1.0, -1.0, z), Point3::new(1.0, -1.0, z), Point3::new(1.0, 1.0, z), Point3::new(-1.0, 1.0, z)])
        };
        let m = Mesh::loft(&[Ring::Pole(Point3::new(0.0, 0.0, 0.0)), square(0.0), square(0.5), Ring::Pole(Point3::new(0.0, 0.0, 0.5))]);
        assert!(m.is_closed());
        let (v, c) = m.volume_and_centroid();
        assert!((v - 2.0).abs() < 1e-5, "{v}");
        assert!((c - Point3::new(0.0, 0.0, 0.25)).norm() < 1e-5);
        assert!(Mesh::cuboid(Vector3::new(0.1, 0.2, 0.3)).is_closed());
        let mut open = Mesh::cuboid(Vector3::new(0.1, 0.2, 0.3));
        open.triangles.pop();
        assert!(!open.is_closed());
        let mut flipped = Mesh::cuboid(Vector3::new(0.1, 0.2, 0.3));
        flipped.triangles[0].swap(0, 1);
        assert!(!flipped.is_closed());
    }

    #[test]
    fn ray_hits_box_face() {
        let m = RayMesh::new(&Mesh::cuboid(Vector3::new(0.05, 0.05, 0.05))).unwrap();
        let hit = m.cast(&Point3::new(0.0, 0.0, 1.0), &-Vector3::z(), 2.0).unwrap();
        assert!((hit.toi - 0.95).abs() < 1e-5);
        assert!((hit.normal - Vector3::z()).norm() < 1e-5);
        assert!(hit.front_facing);
        let inside = m.cast(&Point3::origin(), &Vector3::x(), 1.0).unwrap();
        assert!(!inside.front_facing);
    }
}
