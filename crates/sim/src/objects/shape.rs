//! What a family generator returns, and the small builders the generators share.
use crate::materials::Material;
use crate::mesh::Mesh;
use nalgebra::{Point3, Vector3};
use rand::Rng;

/// How an object's closed surfaces and its physics pieces relate.
pub(super) enum Body {
    /// Touching, non-overlapping convex parts: each is a closed surface and a physics piece.
    Parts(Vec<Mesh>),
    /// One closed, possibly non-convex surface (mug, bowl, ring, star prism). Physics uses
    /// `convex` pieces whose union is the solid, or the surface's hull when `convex` is empty
    /// (which fills a mug's cavity: nothing settles inside).
    Shell { surface: Mesh, convex: Vec<Vec<Point3<f32>>> },
}

/// Geometry produced by a family generator before derived data is computed.
pub(super) struct Shape {
    pub kind: String,
    pub body: Body,
    pub material: Material,
}

impl Shape {
    pub fn parts(kind: &str, parts: Vec<Mesh>, material: Material) -> Shape {
        Shape { kind: kind.to_string(), body: Body::Parts(parts), material }
    }
    /// A shell whose physics is its convex hull.
    pub fn shell(kind: &str, surface: Mesh, material: Material) -> Shape {
        Shape { kind: kind.to_string(), body: Body::Shell { surface, convex: Vec::new() }, material }
    }
    /// A shape of one convex part.
    pub fn single(kind: &str, mesh: Mesh, material: Material) -> Shape {
        Shape::parts(kind, vec![mesh], material)
    }
}

pub(super) fn pick<R: Rng>(rng: &mut R, options: &[fn() -> Material]) -> Material {
    options[rng.random_range(0..options.len())]()
}

pub(super) fn range<R: Rng>(rng: &mut R, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * rng.random::<f32>()
}

/// Cylinder about z, centred at the origin.
pub(super) fn cylinder(r: f32, h: f32, seg: usize) -> Mesh {
    Mesh::revolve(&[(0.0, -h / 2.0), (r, -h / 2.0), (r, h / 2.0), (0.0, h / 2.0)], seg, false)
}

/// Box of half extents `h` centred at `c`.
pub(super) fn cuboid_at(h: Vector3<f32>, c: Vector3<f32>) -> Mesh {
    Mesh::cuboid(h).translated(c)
}

/// Moves touching parts together so the centre of their bounding box is the origin (the
/// bounding sphere about the origin then stays tight).
pub(super) fn centred(mut parts: Vec<Mesh>) -> Vec<Mesh> {
    let (mut lo, mut hi) = (Vector3::repeat(f32::INFINITY), Vector3::repeat(f32::NEG_INFINITY));
    for v in parts.iter().flat_map(|m| &m.vertices) {
        lo = lo.inf(&v.coords);
        hi = hi.sup(&v.coords);
    }
    let shift = -(lo + hi) / 2.0;
    for m in &mut parts {
        for v in &mut m.vertices {
            *v += shift;
        }
    }
    parts
}
