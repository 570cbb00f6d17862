//! The families of the standard world (the 50-object library the shipped model trained on).
//! Their draws from the generator's RNG must not change: datasets on disk name the library
//! only by its configuration.
use super::shape::{Shape, cylinder, pick, range};
use crate::materials::Material;
use crate::mesh::Mesh;
use nalgebra::{Point3, Vector3};
use rand::Rng;
use std::f32::consts::{PI, TAU};

pub(super) fn box_shape<R: Rng>(rng: &mut R) -> Shape {
    use Material as M;
    let h = Vector3::new(range(rng, 0.02, 0.08), range(rng, 0.02, 0.06), range(rng, 0.015, 0.05));
    let mat = pick(rng, &[M::cardboard, M::cardboard, M::plastic, M::foam]);
    Shape::single("box", Mesh::cuboid(h), mat)
}

pub(super) fn flat_pack<R: Rng>(rng: &mut R) -> Shape {
    use Material as M;
    let h = Vector3::new(range(rng, 0.04, 0.10), range(rng, 0.03, 0.08), range(rng, 0.004, 0.0125));
    let mat = pick(rng, &[M::cardboard, M::plastic, M::fabric]);
    Shape::single("flat_pack", Mesh::cuboid(h), mat)
}

pub(super) fn can_or_bottle<R: Rng>(index: usize, seg: usize, rng: &mut R) -> Shape {
    use Material as M;
    let r = range(rng, 0.022, 0.042);
    let h = range(rng, 0.06, 0.16);
    if index.is_multiple_of(2) {
        Shape::single("can", cylinder(r, h, seg), pick(rng, &[M::metal, M::plastic]))
    } else {
        // Bottle: body, shoulder and neck.
        let neck = r * range(rng, 0.3, 0.45);
        let body = h * 0.6;
        let z0 = -h / 2.0;
        let profile = [(0.0, z0), (r, z0), (r, z0 + body), (neck, z0 + body + 0.25 * h), (neck, h / 2.0), (0.0, h / 2.0)];
        Shape::single("bottle", Mesh::revolve(&profile, seg, false), M::plastic())
    }
}

pub(super) fn ball<R: Rng>(seg: usize, rng: &mut R) -> Shape {
    use Material as M;
    let r = range(rng, 0.02, 0.045);
    let rings = 16;
    let profile: Vec<(f32, f32)> = (0..=rings)
        .map(|i| {
            let a = -PI / 2.0 + PI * i as f32 / rings as f32;
            (r * a.cos(), r * a.sin())
        })
        .collect();
    let mat = pick(rng, &[M::rubber, M::plastic, M::foam]);
    Shape::single("ball", Mesh::revolve(&profile, seg, false), mat)
}

pub(super) fn revolved<R: Rng>(index: usize, seg: usize, rng: &mut R) -> Shape {
    use Material as M;
    let mat = pick(rng, &[M::ceramic, M::plastic]);
    let (kind, profile): (&str, Vec<(f32, f32)>) = match index % 3 {
        0 => {
            let (r, h, t) = (range(rng, 0.03, 0.045), range(rng, 0.07, 0.11), 0.005);
            let z0 = -h / 2.0;
            ("mug", vec![(0.0, z0), (r, z0), (r, -z0), (r - t, -z0), (r - t, z0 + t), (0.0, z0 + t)])
        }
        1 => {
            let (r, h, t) = (range(rng, 0.05, 0.08), range(rng, 0.035, 0.06), 0.005);
            let z0 = -h / 2.0;
            let foot = r * 0.5;
            let mut p = vec![(0.0, z0), (foot, z0)];
            // Outer wall: quarter-ellipse from the foot to the rim.
            let steps = 8;
            for i in 1..=steps {
                let a = (PI / 2.0) * i as f32 / steps as f32;
                p.push((foot + (r - foot) * a.sin(), z0 + h * (1.0 - a.cos())));
            }
            for i in (0..=steps).rev() {
                let a = (PI / 2.0) * i as f32 / steps as f32;
                p.push(((foot - t) + (r - t - foot + t) * a.sin(), z0 + t + (h - t) * (1.0 - a.cos())));
            }
            p.push((0.0, z0 + t));
            ("bowl", p)
        }
        _ => {
            let (r, h) = (range(rng, 0.03, 0.045), range(rng, 0.10, 0.16));
            let z0 = -h / 2.0;
            let steps = 10;
            let mut p = vec![(0.0, z0)];
            for i in 0..=steps {
                let s = i as f32 / steps as f32;
                let radius = r * (0.55 + 0.45 * (PI * (s * 0.85 + 0.1)).sin());
                p.push((radius, z0 + h * s));
            }
            p.push((0.0, h / 2.0));
            ("vase", p)
        }
    };
    let mesh = Mesh::revolve(&profile, seg, false);
    if kind == "vase" { Shape::single(kind, mesh, mat) } else { Shape::shell(kind, mesh, mat) }
}

pub(super) fn l_bracket<R: Rng>(rng: &mut R) -> Shape {
    use Material as M;
    let (l1, l2) = (range(rng, 0.05, 0.10), range(rng, 0.03, 0.07));
    let (w, t) = (range(rng, 0.02, 0.05), range(rng, 0.006, 0.015));
    let base = Mesh::cuboid(Vector3::new(l1 / 2.0, w / 2.0, t / 2.0));
    let leg = Mesh::cuboid(Vector3::new(t / 2.0, w / 2.0, l2 / 2.0)).translated(Vector3::new(l1 / 2.0 - t / 2.0, 0.0, t / 2.0 + l2 / 2.0));
    Shape::parts("l_bracket", vec![base, leg], pick(rng, &[M::wood, M::metal, M::plastic]))
}

pub(super) fn rock<R: Rng>(rng: &mut R) -> Shape {
    use Material as M;
    let axes = Vector3::new(range(rng, 0.02, 0.05), range(rng, 0.02, 0.04), range(rng, 0.015, 0.035));
    let n = rng.random_range(14..28);
    let pts: Vec<Point3<f32>> = (0..n)
        .map(|_| {
            let z = range(rng, -1.0, 1.0);
            let a = range(rng, 0.0, TAU);
            let s = (1.0 - z * z).sqrt();
            let k = range(rng, 0.8, 1.0);
            Point3::new(axes.x * s * a.cos() * k, axes.y * s * a.sin() * k, axes.z * z * k)
        })
        .collect();
    Shape::single("rock", Mesh::convex_hull(&pts), pick(rng, &[M::plastic, M::wood, M::rubber]))
}

pub(super) fn ring<R: Rng>(seg: usize, rng: &mut R) -> Shape {
    use Material as M;
    let big = range(rng, 0.028, 0.045);
    let small = range(rng, 0.007, 0.014);
    let steps = 16;
    let profile: Vec<(f32, f32)> = (0..steps)
        .map(|i| {
            let a = -PI / 2.0 + TAU * i as f32 / steps as f32;
            (big + small * a.cos(), small * a.sin())
        })
        .collect();
    let mesh = Mesh::revolve(&profile, seg, true);
    Shape::shell("ring", mesh, pick(rng, &[M::rubber, M::plastic, M::metal]))
}

pub(super) fn thin_tool<R: Rng>(seg: usize, rng: &mut R) -> Shape {
    use Material as M;
    let hr = range(rng, 0.007, 0.012);
    let hl = range(rng, 0.09, 0.15);
    // Handle along x, head box at the +x end.
    let handle = cylinder(hr, hl, seg / 2);
    let handle = Mesh {
        vertices: handle.vertices.iter().map(|p| Point3::new(p.z - hl / 2.0, p.y, p.x)).collect(),
        // The axis swap (x,y,z) -> (z,y,x) mirrors: flip winding to keep faces outward.
        triangles: handle.triangles.iter().map(|t| [t[0], t[2], t[1]]).collect(),
    };
    let head_h = Vector3::new(range(rng, 0.015, 0.04), range(rng, 0.012, 0.035), range(rng, 0.003, 0.012));
    let head = Mesh::cuboid(head_h).translated(Vector3::new(head_h.x, 0.0, 0.0));
    Shape::parts("tool", vec![handle, head], pick(rng, &[M::wood, M::metal, M::plastic]))
}
