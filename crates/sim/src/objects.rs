//! Procedural object library: families, parameters, materials, splits, and the per-object
//! data every other module needs (ray mesh, collision samples, mass properties, gripper class).
use crate::error::{Result, SimError};
pub use crate::materials::Material;
use crate::mesh::{Mesh, RayMesh};
use multigrasp_geometry::Point;
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::parry::shape::SharedShape;
use serde::{Deserialize, Serialize};
use std::f32::consts::{PI, TAU};
use std::sync::Arc;

/// Object families of the issue. The last two are never used for training (novel split).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    Box,
    FlatPack,
    Cylinder,
    Sphere,
    Revolved,
    LBracket,
    IrregularHull,
    Torus,
    ThinTool,
}

impl Family {
    pub const ALL: [Family; 9] = [
        Family::Box,
        Family::FlatPack,
        Family::Cylinder,
        Family::Sphere,
        Family::Revolved,
        Family::LBracket,
        Family::IrregularHull,
        Family::Torus,
        Family::ThinTool,
    ];
    /// Families the model trains on; the others make the novel split.
    pub fn is_trained(self) -> bool {
        !matches!(self, Family::Torus | Family::ThinTool)
    }
}

/// Benchmark split of an object (SPEC §5).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "snake_case")]
pub enum ObjectSplit {
    Seen,
    Similar,
    Novel,
}

/// Which end-effector an object is labelled for (the switching head's target).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GripperClass {
    Parallel,
    Vacuum,
}

/// Library composition and sampling densities.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct LibraryConfig {
    /// Objects per trained family with seen parameters.
    pub seen_per_family: usize,
    /// Objects per trained family with unseen parameters (similar split).
    pub similar_per_family: usize,
    /// Objects per novel family.
    pub novel_per_family: usize,
    /// Surface samples per m² used as the scene's collision points (graspnetAPI checks the
    /// gripper against model points). 62 500 /m² ≈ one point per 4 mm square.
    pub collision_points_per_m2: f32,
    /// Angular segments of revolved meshes.
    pub revolve_segments: usize,
    /// Seed of the procedural parameters (changing it makes a different library).
    pub seed: u64,
    /// Gripper label rule: an object is a vacuum object when it is sealable
    /// (porosity < `vacuum_max_porosity`) and at least `vacuum_min_flat_fraction` of its
    /// surface lies on planar faces of at least `flat_face_min_area` m².
    pub vacuum_min_flat_fraction: f32,
    pub vacuum_max_porosity: f32,
    pub flat_face_min_area: f32,
}

impl Default for LibraryConfig {
    fn default() -> Self {
        LibraryConfig {
            seen_per_family: 4,
            similar_per_family: 2,
            novel_per_family: 4,
            collision_points_per_m2: 62_500.0,
            revolve_segments: 40,
            seed: 2024,
            vacuum_min_flat_fraction: 0.5,
            vacuum_max_porosity: 0.5,
            flat_face_min_area: 1.0e-3,
        }
    }
}

/// One library object with everything derived from its mesh.
#[derive(Debug)]
pub struct ObjectModel {
    pub id: u32,
    pub name: String,
    pub family: Family,
    pub split: ObjectSplit,
    pub material: Material,
    /// Render / ray-cast mesh in the object frame (may be a union of touching convex parts).
    pub(crate) mesh: Mesh,
    /// Convex pieces (vertex sets) used as rapier colliders.
    pub(crate) convex_parts: Vec<Vec<Point3<f32>>>,
    pub(crate) ray: RayMesh,
    /// Surface samples (object frame) used as collision points and label anchors.
    pub surface_points: Vec<Point>,
    pub surface_normals: Vec<Vector3<f32>>,
    pub mass: f32,
    pub center_of_mass: Point3<f32>,
    /// Fraction of the surface area on large planar faces (see `LibraryConfig`).
    pub flatness: f32,
    pub gripper: GripperClass,
    /// Radius of the bounding sphere about the object origin.
    pub radius: f32,
}

/// Serializable description written to `models/` of a dataset.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ObjectInfo {
    pub id: u32,
    pub name: String,
    pub family: Family,
    pub split: ObjectSplit,
    pub material: Material,
    pub mass: f32,
    pub center_of_mass: [f32; 3],
    pub flatness: f32,
    pub gripper: GripperClass,
}

impl ObjectModel {
    pub fn info(&self) -> ObjectInfo {
        ObjectInfo {
            id: self.id,
            name: self.name.clone(),
            family: self.family,
            split: self.split,
            material: self.material.clone(),
            mass: self.mass,
            center_of_mass: self.center_of_mass.coords.into(),
            flatness: self.flatness,
            gripper: self.gripper,
        }
    }
}

/// Geometry produced by a family generator before derived data is computed.
struct Shape {
    kind: String,
    /// Convex parts that together form the object; touching but not overlapping.
    parts: Vec<Mesh>,
    /// A shell (mug, bowl) whose mesh is one non-convex closed surface; physics uses its hull.
    shell: Option<Mesh>,
    material: Material,
}

fn pick<R: Rng>(rng: &mut R, options: &[fn() -> Material]) -> Material {
    options[rng.random_range(0..options.len())]()
}

fn range<R: Rng>(rng: &mut R, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * rng.random::<f32>()
}

fn cylinder(r: f32, h: f32, seg: usize) -> Mesh {
    Mesh::revolve(&[(0.0, -h / 2.0), (r, -h / 2.0), (r, h / 2.0), (0.0, h / 2.0)], seg, false)
}

/// One object of `family` (the `index`-th of its family selects variants such as can or bottle),
/// with `seg` segments around revolved parts; draws its dimensions and material from `rng`.
fn generate_shape<R: Rng>(family: Family, index: usize, seg: usize, rng: &mut R) -> Shape {
    match family {
        Family::Box => box_shape(rng),
        Family::FlatPack => flat_pack(rng),
        Family::Cylinder => can_or_bottle(index, seg, rng),
        Family::Sphere => ball(seg, rng),
        Family::Revolved => revolved(index, seg, rng),
        Family::LBracket => l_bracket(rng),
        Family::IrregularHull => rock(rng),
        Family::Torus => ring(seg, rng),
        Family::ThinTool => thin_tool(seg, rng),
    }
}

/// A shape of one part.
fn single(kind: &str, mesh: Mesh, material: Material) -> Shape {
    Shape { kind: kind.to_string(), parts: vec![mesh], shell: None, material }
}

fn box_shape<R: Rng>(rng: &mut R) -> Shape {
    use Material as M;
    let h = Vector3::new(range(rng, 0.02, 0.08), range(rng, 0.02, 0.06), range(rng, 0.015, 0.05));
    let mat = pick(rng, &[M::cardboard, M::cardboard, M::plastic, M::foam]);
    single("box", Mesh::cuboid(h), mat)
}

fn flat_pack<R: Rng>(rng: &mut R) -> Shape {
    use Material as M;
    let h = Vector3::new(range(rng, 0.04, 0.10), range(rng, 0.03, 0.08), range(rng, 0.004, 0.0125));
    let mat = pick(rng, &[M::cardboard, M::plastic, M::fabric]);
    single("flat_pack", Mesh::cuboid(h), mat)
}

fn can_or_bottle<R: Rng>(index: usize, seg: usize, rng: &mut R) -> Shape {
    use Material as M;
    let r = range(rng, 0.022, 0.042);
    let h = range(rng, 0.06, 0.16);
    if index.is_multiple_of(2) {
        single("can", cylinder(r, h, seg), pick(rng, &[M::metal, M::plastic]))
    } else {
        // Bottle: body, shoulder and neck.
        let neck = r * range(rng, 0.3, 0.45);
        let body = h * 0.6;
        let z0 = -h / 2.0;
        let profile = [(0.0, z0), (r, z0), (r, z0 + body), (neck, z0 + body + 0.25 * h), (neck, h / 2.0), (0.0, h / 2.0)];
        single("bottle", Mesh::revolve(&profile, seg, false), M::plastic())
    }
}

fn ball<R: Rng>(seg: usize, rng: &mut R) -> Shape {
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
    single("ball", Mesh::revolve(&profile, seg, false), mat)
}

fn revolved<R: Rng>(index: usize, seg: usize, rng: &mut R) -> Shape {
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
    if kind == "vase" { single(kind, mesh, mat) } else { Shape { kind: kind.to_string(), parts: vec![], shell: Some(mesh), material: mat } }
}

fn l_bracket<R: Rng>(rng: &mut R) -> Shape {
    use Material as M;
    let (l1, l2) = (range(rng, 0.05, 0.10), range(rng, 0.03, 0.07));
    let (w, t) = (range(rng, 0.02, 0.05), range(rng, 0.006, 0.015));
    let base = Mesh::cuboid(Vector3::new(l1 / 2.0, w / 2.0, t / 2.0));
    let leg = Mesh::cuboid(Vector3::new(t / 2.0, w / 2.0, l2 / 2.0)).translated(Vector3::new(l1 / 2.0 - t / 2.0, 0.0, t / 2.0 + l2 / 2.0));
    Shape { kind: "l_bracket".into(), parts: vec![base, leg], shell: None, material: pick(rng, &[M::wood, M::metal, M::plastic]) }
}

fn rock<R: Rng>(rng: &mut R) -> Shape {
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
    single("rock", Mesh::convex_hull(&pts), pick(rng, &[M::plastic, M::wood, M::rubber]))
}

fn ring<R: Rng>(seg: usize, rng: &mut R) -> Shape {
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
    Shape { kind: "ring".into(), parts: vec![], shell: Some(mesh), material: pick(rng, &[M::rubber, M::plastic, M::metal]) }
}

fn thin_tool<R: Rng>(seg: usize, rng: &mut R) -> Shape {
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
    Shape { kind: "tool".into(), parts: vec![handle, head], shell: None, material: pick(rng, &[M::wood, M::metal, M::plastic]) }
}

/// Area fraction on planar faces of at least `min_area` (coplanar triangle clusters).
fn flatness(mesh: &Mesh, min_area: f32) -> f32 {
    const NORMAL_COS: f32 = 0.996; // 5°
    const PLANE_TOL: f32 = 0.002; // m
    let mut tris: Vec<(f32, Vector3<f32>, f32)> = mesh
        .triangles
        .iter()
        .filter_map(|t| {
            let a = mesh.vertices[t[0] as usize];
            let b = mesh.vertices[t[1] as usize];
            let c = mesh.vertices[t[2] as usize];
            let cr = (b - a).cross(&(c - a));
            let area = 0.5 * cr.norm();
            (area > 1e-12).then(|| {
                let n = cr.normalize();
                (area, n, n.dot(&a.coords))
            })
        })
        .collect();
    tris.sort_by(|a, b| b.0.total_cmp(&a.0));
    let total: f32 = tris.iter().map(|t| t.0).sum();
    let mut clusters: Vec<(Vector3<f32>, f32, f32)> = Vec::new();
    for (area, n, d) in tris {
        match clusters.iter_mut().find(|c| c.0.dot(&n) > NORMAL_COS && (c.1 - d).abs() < PLANE_TOL) {
            Some(c) => c.2 += area,
            None => clusters.push((n, d, area)),
        }
    }
    if total <= 0.0 {
        return 0.0;
    }
    clusters.iter().filter(|c| c.2 >= min_area).map(|c| c.2).sum::<f32>() / total
}

fn build_model(id: u32, family: Family, split: ObjectSplit, index: usize, cfg: &LibraryConfig) -> Result<ObjectModel> {
    let seed = cfg.seed ^ (u64::from(id) + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let shape = generate_shape(family, index, cfg.revolve_segments, &mut rng);
    let name = format!("{:03}_{}", id, shape.kind);
    let degenerate = |reason: &str| SimError::DegenerateMesh { name: name.clone(), reason: reason.into() };

    let mut mesh = Mesh::default();
    let mut convex_parts = Vec::new();
    let mut part_shapes = Vec::new();
    if let Some(shell) = &shape.shell {
        mesh.append(shell);
        convex_parts.push(shell.vertices.clone());
    }
    for part in &shape.parts {
        mesh.append(part);
        convex_parts.push(part.vertices.clone());
        let pts: Vec<_> = part.vertices.iter().map(crate::math::pt_to_glam).collect();
        part_shapes.push(SharedShape::convex_hull(&pts).ok_or_else(|| degenerate("convex part"))?);
    }
    let ray = RayMesh::new(&mesh).ok_or_else(|| degenerate("triangle mesh rejected by parry"))?;

    // Mass properties: parts are disjoint closed meshes, so volumes add.
    let mut volume = 0.0;
    let mut moment = Vector3::zeros();
    for m in shape.shell.iter().chain(shape.parts.iter()) {
        let (v, c) = m.volume_and_centroid();
        volume += v;
        moment += c.coords * v;
    }
    if volume <= 0.0 {
        return Err(degenerate("non-positive volume"));
    }
    let center_of_mass = Point3::from(moment / volume);
    let mass = volume * shape.material.density;

    // Surface samples; in multi-part objects drop samples on the faces shared between parts.
    let area = mesh.area();
    let n_samples = ((area * cfg.collision_points_per_m2).ceil() as usize).max(64);
    let raw = mesh.sample_surface(n_samples, &mut rng);
    let mut surface_points = Vec::with_capacity(raw.len());
    let mut surface_normals = Vec::with_capacity(raw.len());
    for (p, n) in raw {
        let gp = crate::math::pt_to_glam(&p);
        let inside_count = part_shapes.iter().filter(|s| s.distance_to_local_point(gp, true) < 1e-4).count();
        // A sample on one part's surface is at distance 0 from that part; a second part at
        // distance ~0 means the sample lies on an internal shared face.
        if part_shapes.len() > 1 && inside_count > 1 {
            continue;
        }
        surface_points.push([p.x, p.y, p.z]);
        surface_normals.push(n);
    }
    let flatness = flatness(&mesh, cfg.flat_face_min_area);
    let gripper = if shape.material.porosity < cfg.vacuum_max_porosity && flatness >= cfg.vacuum_min_flat_fraction {
        GripperClass::Vacuum
    } else {
        GripperClass::Parallel
    };
    let radius = mesh.vertices.iter().map(|v| v.coords.norm()).fold(0.0, f32::max);
    Ok(ObjectModel {
        id,
        name,
        family,
        split,
        material: shape.material,
        mesh,
        convex_parts,
        ray,
        surface_points,
        surface_normals,
        mass,
        center_of_mass,
        flatness,
        gripper,
        radius,
    })
}

/// The object library, indexed by object id (dense, 0-based; label PNGs store id + 1).
#[derive(Debug, Clone)]
pub struct ObjectLibrary {
    pub config: LibraryConfig,
    pub objects: Vec<Arc<ObjectModel>>,
}

impl ObjectLibrary {
    pub fn new(config: LibraryConfig) -> Result<Self> {
        let mut plan = Vec::new();
        for family in Family::ALL {
            if family.is_trained() {
                for i in 0..config.seen_per_family {
                    plan.push((family, ObjectSplit::Seen, i));
                }
                for i in 0..config.similar_per_family {
                    plan.push((family, ObjectSplit::Similar, config.seen_per_family + i));
                }
            } else {
                for i in 0..config.novel_per_family {
                    plan.push((family, ObjectSplit::Novel, i));
                }
            }
        }
        if plan.len() > 254 {
            return Err(SimError::InvalidConfig {
                field: "library",
                reason: format!("{} objects do not fit the 8-bit label image", plan.len()),
            });
        }
        use rayon::prelude::*;
        let objects = plan
            .par_iter()
            .enumerate()
            .map(|(id, &(family, split, index))| build_model(id as u32, family, split, index, &config).map(Arc::new))
            .collect::<Result<Vec<_>>>()?;
        Ok(ObjectLibrary { config, objects })
    }

    pub fn standard() -> Result<Self> {
        Self::new(LibraryConfig::default())
    }

    pub fn get(&self, id: u32) -> Result<&Arc<ObjectModel>> {
        self.objects.get(id as usize).ok_or(SimError::UnknownObject(id))
    }

    pub fn ids_in(&self, split: ObjectSplit) -> Vec<u32> {
        self.objects.iter().filter(|o| o.split == split).map(|o| o.id).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn library_has_all_families_and_splits() {
        let lib = ObjectLibrary::standard().unwrap();
        assert!(lib.objects.len() >= 40);
        for f in Family::ALL {
            assert!(lib.objects.iter().any(|o| o.family == f), "{f:?}");
        }
        for o in &lib.objects {
            assert!(o.mass > 0.0 && o.mass < 3.0, "{} mass {}", o.name, o.mass);
            assert!(o.surface_points.len() >= 64, "{}", o.name);
            assert_eq!(o.split == ObjectSplit::Novel, !o.family.is_trained());
        }
        assert!(!lib.ids_in(ObjectSplit::Similar).is_empty());
        // The flatness rule sends boxes to vacuum and balls to parallel.
        let class_of =
            |f: Family| lib.objects.iter().filter(|o| o.family == f && o.material.porosity < 0.5).map(|o| o.gripper).collect::<Vec<_>>();
        assert!(class_of(Family::Box).iter().all(|&g| g == GripperClass::Vacuum));
        assert!(class_of(Family::Sphere).iter().all(|&g| g == GripperClass::Parallel));
    }

    #[test]
    fn library_is_deterministic() {
        let a = ObjectLibrary::standard().unwrap();
        let b = ObjectLibrary::standard().unwrap();
        for (x, y) in a.objects.iter().zip(&b.objects) {
            assert_eq!(x.mesh.vertices, y.mesh.vertices);
            assert_eq!(x.surface_points, y.surface_points);
        }
    }
}
