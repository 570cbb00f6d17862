//! The families the wide world adds to the standard ones: unions of 2-5 primitives, superquadrics,
//! extruded convex and concave polygons, thin-walled open containers, random revolved profiles,
//! dented meshes, small parts and large cartons. Sizes in metres, from 1 cm pins to 30 cm cartons.
use super::shape::{Body, Shape, centred, cuboid_at, cylinder, pick, range};
use crate::materials::Material;
use crate::mesh::{Mesh, Ring};
use nalgebra::{Point3, Vector3};
use rand::Rng;
use std::f32::consts::{FRAC_PI_2, PI, TAU};

/// Effective-density spread of goods of one material (fill level, wall thickness).
const DENSITY_SCALE: (f32, f32) = (0.7, 1.3);

fn material<R: Rng>(rng: &mut R, options: &[fn() -> Material]) -> Material {
    let m = pick(rng, options);
    m.with_density_scale(range(rng, DENSITY_SCALE.0, DENSITY_SCALE.1))
}

fn v(x: f32, y: f32, z: f32) -> Vector3<f32> {
    Vector3::new(x, y, z)
}

/// A T in the xy plane: a bar with a stem from the middle of one side.
pub(super) fn tee_block<R: Rng>(rng: &mut R) -> Shape {
    use Material as M;
    let (bar_l, bar_w, t) = (range(rng, 0.06, 0.14), range(rng, 0.015, 0.04), range(rng, 0.01, 0.03));
    let (stem_l, stem_w) = (range(rng, 0.04, 0.10), range(rng, 0.012, bar_l * 0.4));
    let bar = cuboid_at(v(bar_l / 2.0, bar_w / 2.0, t / 2.0), v(0.0, bar_w / 2.0, 0.0));
    let stem = cuboid_at(v(stem_w / 2.0, stem_l / 2.0, t / 2.0), v(0.0, -stem_l / 2.0, 0.0));
    Shape::parts("tee", centred(vec![bar, stem]), material(rng, &[M::wood, M::plastic, M::metal]))
}

/// A plus in the xy plane: a bar with an arm on each side, the arms off centre by up to a third.
pub(super) fn cross_block<R: Rng>(rng: &mut R) -> Shape {
    use Material as M;
    let (bar_l, bar_w, t) = (range(rng, 0.06, 0.14), range(rng, 0.015, 0.035), range(rng, 0.01, 0.03));
    let arm_w = range(rng, 0.012, 0.035);
    let offset = range(rng, -1.0, 1.0) * (bar_l / 2.0 - arm_w / 2.0) / 3.0;
    let mut parts = vec![cuboid_at(v(bar_l / 2.0, bar_w / 2.0, t / 2.0), Vector3::zeros())];
    for side in [-1.0, 1.0] {
        let arm_l = range(rng, 0.02, 0.06);
        parts.push(cuboid_at(v(arm_w / 2.0, arm_l / 2.0, t / 2.0), v(offset, side * (bar_w / 2.0 + arm_l / 2.0), 0.0)));
    }
    Shape::parts("cross", centred(parts), material(rng, &[M::wood, M::plastic, M::metal]))
}

/// A U-channel: a base plate with a flange standing on each end.
pub(super) fn u_channel<R: Rng>(rng: &mut R) -> Shape {
    use Material as M;
    let (l, w, t) = (range(rng, 0.05, 0.14), range(rng, 0.02, 0.06), range(rng, 0.003, 0.01));
    let flange = range(rng, 0.015, 0.05);
    let mut parts = vec![cuboid_at(v(l / 2.0, w / 2.0, t / 2.0), Vector3::zeros())];
    for side in [-1.0, 1.0] {
        parts.push(cuboid_at(v(t / 2.0, w / 2.0, flange / 2.0), v(side * (l / 2.0 - t / 2.0), 0.0, t / 2.0 + flange / 2.0)));
    }
    Shape::parts("u_channel", centred(parts), material(rng, &[M::metal, M::plastic, M::wood]))
}

/// 2-5 cylinders and boxes stacked along z (stepped shafts, stacked packs, toy towers).
pub(super) fn stacked<R: Rng>(seg: usize, rng: &mut R) -> Shape {
    use Material as M;
    let tiers = rng.random_range(2..=5);
    let mut z = 0.0;
    let mut parts = Vec::with_capacity(tiers);
    for _ in 0..tiers {
        let h = range(rng, 0.01, 0.045);
        let part = if rng.random_bool(0.5) {
            cylinder(range(rng, 0.01, 0.045), h, seg)
        } else {
            Mesh::cuboid(v(range(rng, 0.01, 0.045), range(rng, 0.01, 0.045), h / 2.0))
        };
        parts.push(part.translated(v(0.0, 0.0, z + h / 2.0)));
        z += h;
    }
    Shape::parts("stacked", centred(parts), material(rng, &[M::plastic, M::wood, M::metal, M::cardboard]))
}

/// A box with a carry handle on top: two posts and a bar.
pub(super) fn handled_box<R: Rng>(rng: &mut R) -> Shape {
    use Material as M;
    let body = v(range(rng, 0.04, 0.10), range(rng, 0.03, 0.07), range(rng, 0.02, 0.06));
    let post = range(rng, 0.004, 0.01);
    let post_h = range(rng, 0.015, 0.04);
    let bar_t = range(rng, 0.005, 0.012);
    let reach = range(rng, 0.3, 0.8) * (body.x - post);
    let top = body.z;
    let mut parts = vec![Mesh::cuboid(body)];
    for side in [-1.0, 1.0] {
        parts.push(cuboid_at(v(post, post, post_h / 2.0), v(side * reach, 0.0, top + post_h / 2.0)));
    }
    parts.push(cuboid_at(v(reach + post, post, bar_t / 2.0), v(0.0, 0.0, top + post_h + bar_t / 2.0)));
    Shape::parts("handled_box", centred(parts), material(rng, &[M::plastic, M::metal, M::cardboard]))
}

/// Two discs on a bar (dumbbells, spools without a flange gap, axles with wheels).
pub(super) fn dumbbell<R: Rng>(seg: usize, rng: &mut R) -> Shape {
    use Material as M;
    let (bar_r, bar_l) = (range(rng, 0.006, 0.015), range(rng, 0.04, 0.14));
    let mut parts = vec![cylinder(bar_r, bar_l, seg)];
    for side in [-1.0, 1.0] {
        let (r, t) = (range(rng, bar_r * 1.8, 0.045), range(rng, 0.008, 0.03));
        parts.push(cylinder(r, t, seg).translated(v(0.0, 0.0, side * (bar_l / 2.0 + t / 2.0))));
    }
    Shape::parts("dumbbell", centred(parts), material(rng, &[M::plastic, M::rubber, M::wood, M::metal]))
}

/// `sign(x)·|x|^e`: the superquadric's signed power.
fn spow(x: f32, e: f32) -> f32 {
    x.signum() * x.abs().powf(e)
}

/// Superellipsoid with half axes `a` and exponents `e1` (latitude), `e2` (longitude); convex
/// for exponents up to 2.
fn superellipsoid(a: Vector3<f32>, e1: f32, e2: f32, rings: usize, seg: usize) -> Mesh {
    let mut loft = vec![Ring::Pole(Point3::new(0.0, 0.0, -a.z))];
    for i in 1..rings {
        let eta = -FRAC_PI_2 + PI * i as f32 / rings as f32;
        let (ce, se) = (spow(eta.cos(), e1), spow(eta.sin(), e1));
        loft.push(Ring::Loop(
            (0..seg)
                .map(|s| {
                    let w = TAU * s as f32 / seg as f32;
                    Point3::new(a.x * ce * spow(w.cos(), e2), a.y * ce * spow(w.sin(), e2), a.z * se)
                })
                .collect(),
        ));
    }
    loft.push(Ring::Pole(Point3::new(0.0, 0.0, a.z)));
    Mesh::loft(&loft)
}

pub(super) fn superquadric<R: Rng>(seg: usize, rng: &mut R) -> Shape {
    use Material as M;
    let a = v(range(rng, 0.015, 0.06), range(rng, 0.015, 0.05), range(rng, 0.015, 0.05));
    let (e1, e2) = (range(rng, 0.25, 1.9), range(rng, 0.25, 1.9));
    let mesh = superellipsoid(a, e1, e2, 16, seg);
    Shape::single("superquadric", mesh, material(rng, &[M::rubber, M::plastic, M::wood, M::foam]))
}

/// A pillow: a flat superellipsoid with a near-square outline and pinched edges.
pub(super) fn pouch<R: Rng>(seg: usize, rng: &mut R) -> Shape {
    use Material as M;
    let a = v(range(rng, 0.04, 0.10), range(rng, 0.03, 0.07), range(rng, 0.008, 0.02));
    let mesh = superellipsoid(a, range(rng, 0.6, 1.2), range(rng, 0.15, 0.4), 12, seg);
    Shape::single("pouch", mesh, material(rng, &[M::film, M::film, M::fabric]))
}

/// Prism over a polygon that is star-shaped about the origin (counter-clockwise), from z = -h/2
/// to h/2; the caps are fans from the origin.
fn prism(polygon: &[(f32, f32)], h: f32) -> Mesh {
    let ring = |z: f32| Ring::Loop(polygon.iter().map(|&(x, y)| Point3::new(x, y, z)).collect());
    Mesh::loft(&[Ring::Pole(Point3::new(0.0, 0.0, -h / 2.0)), ring(-h / 2.0), ring(h / 2.0), Ring::Pole(Point3::new(0.0, 0.0, h / 2.0))])
}

/// `n` angles around the circle, evenly spaced and jittered by up to `jitter` of a step
/// (so they stay in order).
fn polygon_angles<R: Rng>(rng: &mut R, n: usize, jitter: f32) -> Vec<f32> {
    let step = TAU / n as f32;
    let phase = range(rng, 0.0, TAU);
    (0..n).map(|i| phase + step * (i as f32 + range(rng, -jitter, jitter))).collect()
}

/// Extruded convex polygon (3-9 vertices on an ellipse): wedges, hexagonal bars, plates.
pub(super) fn convex_prism<R: Rng>(rng: &mut R) -> Shape {
    use Material as M;
    let n = rng.random_range(3..=9);
    let (ax, ay, h) = (range(rng, 0.02, 0.07), range(rng, 0.015, 0.05), range(rng, 0.01, 0.08));
    let polygon: Vec<(f32, f32)> = polygon_angles(rng, n, 0.35).into_iter().map(|a| (ax * a.cos(), ay * a.sin())).collect();
    Shape::single("convex_prism", prism(&polygon, h), material(rng, &[M::cardboard, M::plastic, M::wood]))
}

/// Extruded star (5-12 points alternating between outer and inner radii): concave in plan.
/// Physics gets the exact solid as the fan's triangular prisms.
pub(super) fn star_prism<R: Rng>(rng: &mut R) -> Shape {
    use Material as M;
    let n = 2 * rng.random_range(3..=6);
    let (r, h) = (range(rng, 0.025, 0.07), range(rng, 0.01, 0.06));
    let polygon: Vec<(f32, f32)> = polygon_angles(rng, n, 0.2)
        .into_iter()
        .enumerate()
        .map(|(i, a)| {
            let k = if i % 2 == 0 { range(rng, 0.8, 1.0) } else { range(rng, 0.35, 0.7) };
            (r * k * a.cos(), r * k * a.sin())
        })
        .collect();
    let convex = (0..n)
        .map(|i| {
            let (p, q) = (polygon[i], polygon[(i + 1) % n]);
            [-h / 2.0, h / 2.0]
                .iter()
                .flat_map(|&z| [Point3::new(0.0, 0.0, z), Point3::new(p.0, p.1, z), Point3::new(q.0, q.1, z)])
                .collect()
        })
        .collect();
    Shape {
        kind: "star_prism".into(),
        body: Body::Shell { surface: prism(&polygon, h), convex },
        material: material(rng, &[M::plastic, M::wood, M::cardboard]),
    }
}

/// Tapered thin-walled cup without a handle.
pub(super) fn cup<R: Rng>(seg: usize, rng: &mut R) -> Shape {
    use Material as M;
    let (rb, h, t) = (range(rng, 0.022, 0.04), range(rng, 0.06, 0.12), range(rng, 0.0015, 0.003));
    let rt = rb * range(rng, 1.1, 1.4);
    let z0 = -h / 2.0;
    let profile = [(0.0, z0), (rb, z0), (rt, -z0), (rt - t, -z0), (rb - t, z0 + t), (0.0, z0 + t)];
    Shape::shell("cup", Mesh::revolve(&profile, seg, false), material(rng, &[M::paper, M::polypropylene]))
}

/// Open rectangular box: a floor and four walls as touching plates, so the cavity is real for
/// the physics too.
fn open_box(kind: &str, length: f32, width: f32, wall_h: f32, t: f32, material: Material) -> Shape {
    let floor = cuboid_at(v(length / 2.0, width / 2.0, t / 2.0), Vector3::zeros());
    let z = t / 2.0 + wall_h / 2.0;
    let mut parts = vec![floor];
    for side in [-1.0, 1.0] {
        parts.push(cuboid_at(v(length / 2.0, t / 2.0, wall_h / 2.0), v(0.0, side * (width / 2.0 - t / 2.0), z)));
        parts.push(cuboid_at(v(t / 2.0, width / 2.0 - t, wall_h / 2.0), v(side * (length / 2.0 - t / 2.0), 0.0, z)));
    }
    Shape::parts(kind, centred(parts), material)
}

pub(super) fn tray<R: Rng>(rng: &mut R) -> Shape {
    use Material as M;
    let (l, w) = (range(rng, 0.08, 0.2), range(rng, 0.06, 0.15));
    let (wall, t) = (range(rng, 0.01, 0.03), range(rng, 0.003, 0.006));
    open_box("tray", l, w, wall, t, material(rng, &[M::polypropylene, M::cardboard, M::metal]))
}

pub(super) fn small_bin<R: Rng>(rng: &mut R) -> Shape {
    use Material as M;
    let (l, w) = (range(rng, 0.1, 0.2), range(rng, 0.08, 0.15));
    let (wall, t) = (range(rng, 0.05, 0.12), range(rng, 0.003, 0.005));
    open_box("bin", l, w, wall, t, material(rng, &[M::polypropylene, M::polypropylene, M::cardboard]))
}

/// A solid of revolution through 5-8 random radii, smoothly interpolated: bottles, jars,
/// spools, knobs, vases.
pub(super) fn lathe<R: Rng>(seg: usize, rng: &mut R) -> Shape {
    use Material as M;
    let (r, h) = (range(rng, 0.015, 0.05), range(rng, 0.04, 0.2));
    let knots: Vec<f32> = (0..rng.random_range(5..=8)).map(|_| r * range(rng, 0.3, 1.0)).collect();
    let samples = 24;
    let mut profile = vec![(0.0, -h / 2.0)];
    for i in 0..=samples {
        let s = i as f32 / samples as f32 * (knots.len() - 1) as f32;
        let k = (s.floor() as usize).min(knots.len() - 2);
        let f = s - k as f32;
        let smooth = f * f * (3.0 - 2.0 * f);
        profile.push((knots[k] + (knots[k + 1] - knots[k]) * smooth, -h / 2.0 + h * i as f32 / samples as f32));
    }
    profile.push((0.0, h / 2.0));
    Shape::shell("lathe", Mesh::revolve(&profile, seg, false), material(rng, &[M::plastic, M::glass, M::wood, M::ceramic]))
}

/// An ellipsoid with 2-5 dents and 1.5 % radial noise on every vertex (crushed cans, dented
/// packaging, fruit).
pub(super) fn dented_hull<R: Rng>(seg: usize, rng: &mut R) -> Shape {
    use Material as M;
    let a = v(range(rng, 0.02, 0.06), range(rng, 0.02, 0.05), range(rng, 0.02, 0.05));
    let dents: Vec<(Vector3<f32>, f32, f32)> = (0..rng.random_range(2..=5))
        .map(|_| {
            let z = range(rng, -1.0, 1.0);
            let phi = range(rng, 0.0, TAU);
            let s = (1.0 - z * z).sqrt();
            (v(s * phi.cos(), s * phi.sin(), z), range(rng, 0.08, 0.3), range(rng, 0.3, 0.7))
        })
        .collect();
    let mut mesh = superellipsoid(a, 1.0, 1.0, 14, seg.min(32));
    for p in &mut mesh.vertices {
        let dir = (p.coords.component_div(&a)).normalize();
        let dent: f32 = dents.iter().map(|(c, depth, width)| depth * (-(dir.angle(c) / width).powi(2)).exp()).sum();
        let scale = (1.0 - dent).max(0.4) * (1.0 + range(rng, -0.015, 0.015));
        *p = Point3::from(p.coords * scale);
    }
    Shape::shell("dented", mesh, material(rng, &[M::plastic, M::metal, M::rubber, M::cardboard]))
}

/// Small hardware of 1-3 cm: hex nuts (without the bore), bolts, pins.
pub(super) fn small_part<R: Rng>(index: usize, seg: usize, rng: &mut R) -> Shape {
    use Material as M;
    let hex = |r: f32, h: f32| {
        prism(&(0..6).map(|i| (r * (TAU * i as f32 / 6.0).cos(), r * (TAU * i as f32 / 6.0).sin())).collect::<Vec<_>>(), h)
    };
    match index % 3 {
        0 => Shape::single("nut", hex(range(rng, 0.006, 0.012), range(rng, 0.005, 0.01)), material(rng, &[M::steel, M::polypropylene])),
        1 => {
            let (head_r, head_h) = (range(rng, 0.006, 0.01), range(rng, 0.004, 0.007));
            let (shank_r, shank_l) = (range(rng, 0.0025, 0.005).min(head_r * 0.7), range(rng, 0.015, 0.03));
            let head = hex(head_r, head_h).translated(v(0.0, 0.0, shank_l + head_h / 2.0));
            let shank = cylinder(shank_r, shank_l, seg / 2).translated(v(0.0, 0.0, shank_l / 2.0));
            Shape::parts("bolt", centred(vec![shank, head]), material(rng, &[M::steel]))
        }
        _ => Shape::single(
            "pin",
            cylinder(range(rng, 0.003, 0.006), range(rng, 0.015, 0.03), seg / 2),
            material(rng, &[M::steel, M::wood, M::polypropylene]),
        ),
    }
}

/// Shipping cartons of 15-30 cm.
pub(super) fn large_carton<R: Rng>(rng: &mut R) -> Shape {
    let h = v(range(rng, 0.075, 0.15), range(rng, 0.06, 0.125), range(rng, 0.04, 0.10));
    // Shipping cartons hold 0.3-1.5 times the library's cardboard effective density.
    Shape::single("carton", Mesh::cuboid(h), Material::cardboard().with_density_scale(range(rng, 0.3, 1.5)))
}

/// An open tube lying on its side (pipe offcuts, cardboard tubes); the bore is part of the mesh.
pub(super) fn pipe<R: Rng>(seg: usize, rng: &mut R) -> Shape {
    use Material as M;
    let ro = range(rng, 0.01, 0.03);
    let ri = ro * range(rng, 0.5, 0.85);
    let h = range(rng, 0.03, 0.1);
    let profile = [(ri, -h), (ro, -h), (ro, h), (ri, h)];
    Shape::shell("pipe", Mesh::revolve(&profile, seg, true), material(rng, &[M::plastic, M::metal, M::cardboard]))
}
