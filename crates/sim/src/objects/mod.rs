//! Procedural object library: families, parameters, materials, splits, and the per-object
//! data every other module needs (ray mesh, collision samples, mass properties, gripper class).
pub mod import;
mod shape;
mod standard;
mod wide;

use crate::error::{Result, SimError};
pub use crate::materials::Material;
use crate::mesh::{Mesh, RayMesh};
use multigrasp_geometry::Point;
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::parry::shape::SharedShape;
use serde::{Deserialize, Serialize};
use shape::{Body, Shape};
use std::sync::Arc;

/// Object families. The standard world uses the first nine; the wide world all of them.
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
    TeeBlock,
    CrossBlock,
    UChannel,
    Stacked,
    HandledBox,
    Dumbbell,
    Superquadric,
    Pouch,
    ConvexPrism,
    StarPrism,
    Cup,
    Tray,
    SmallBin,
    Lathe,
    DentedHull,
    SmallPart,
    LargeCarton,
    Pipe,
    /// A user's own item (`multigrasp objects import`).
    Imported,
}

impl Family {
    /// Every family, in the wide library's order.
    pub const ALL: [Family; 27] = [
        Family::Box,
        Family::FlatPack,
        Family::Cylinder,
        Family::Sphere,
        Family::Revolved,
        Family::LBracket,
        Family::IrregularHull,
        Family::Torus,
        Family::ThinTool,
        Family::TeeBlock,
        Family::CrossBlock,
        Family::UChannel,
        Family::Stacked,
        Family::HandledBox,
        Family::Dumbbell,
        Family::Superquadric,
        Family::Pouch,
        Family::ConvexPrism,
        Family::StarPrism,
        Family::Cup,
        Family::Tray,
        Family::SmallBin,
        Family::Lathe,
        Family::DentedHull,
        Family::SmallPart,
        Family::LargeCarton,
        Family::Pipe,
    ];
    /// The standard world's families: the first nine, in library order.
    pub const STANDARD: &'static [Family] = Family::ALL.as_slice().split_at(9).0;
}

/// Which object world a library is drawn from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum World {
    /// Nine families, 50 objects: the world the shipped model was trained in.
    #[default]
    Standard,
    /// All 27 families: unions of primitives, superquadrics, extruded convex and concave
    /// polygons, open containers, revolved profiles, dented meshes, 1 cm parts to 30 cm cartons.
    Wide,
}

impl World {
    pub fn families(self) -> &'static [Family] {
        match self {
            World::Standard => Family::STANDARD,
            World::Wide => &Family::ALL,
        }
    }

    /// Families the model trains on; the others make the novel split (families never seen in
    /// training).
    pub fn trains_on(self, family: Family) -> bool {
        use Family as F;
        match self {
            World::Standard => !matches!(family, F::Torus | F::ThinTool),
            World::Wide => !matches!(family, F::Torus | F::ThinTool | F::CrossBlock | F::DentedHull | F::Pouch | F::Dumbbell),
        }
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
    /// The families to draw from (absent in datasets written before the wide world: standard).
    #[serde(default)]
    pub world: World,
    /// Imported items added after the generated objects (ids continue from them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub catalogue: Option<import::CatalogueRef>,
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
            world: World::Standard,
            catalogue: None,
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

impl LibraryConfig {
    /// The library of `world`, with the imported items of the catalogue in `catalogue` when
    /// given (named by its sha256).
    pub fn of(world: World, catalogue: Option<&std::path::Path>) -> Result<Self> {
        let base = match world {
            World::Standard => LibraryConfig::default(),
            World::Wide => LibraryConfig::wide(),
        };
        Ok(LibraryConfig { catalogue: catalogue.map(import::Catalogue::reference).transpose()?, ..base })
    }

    /// The wide world: 21 trained families of 36 seen and 8 similar objects, 6 novel families
    /// of 40 (1 164 objects).
    pub fn wide() -> Self {
        LibraryConfig { world: World::Wide, seen_per_family: 36, similar_per_family: 8, novel_per_family: 40, ..LibraryConfig::default() }
    }
}

/// One object of `family` (the `index`-th of its family selects variants such as can or bottle),
/// with `seg` segments around revolved parts; draws its dimensions and material from `rng`.
fn generate_shape<R: Rng>(family: Family, index: usize, seg: usize, rng: &mut R) -> Shape {
    use Family as F;
    match family {
        F::Box => standard::box_shape(rng),
        F::FlatPack => standard::flat_pack(rng),
        F::Cylinder => standard::can_or_bottle(index, seg, rng),
        F::Sphere => standard::ball(seg, rng),
        F::Revolved => standard::revolved(index, seg, rng),
        F::LBracket => standard::l_bracket(rng),
        F::IrregularHull => standard::rock(rng),
        F::Torus => standard::ring(seg, rng),
        F::ThinTool => standard::thin_tool(seg, rng),
        F::TeeBlock => wide::tee_block(rng),
        F::CrossBlock => wide::cross_block(rng),
        F::UChannel => wide::u_channel(rng),
        F::Stacked => wide::stacked(seg, rng),
        F::HandledBox => wide::handled_box(rng),
        F::Dumbbell => wide::dumbbell(seg, rng),
        F::Superquadric => wide::superquadric(seg, rng),
        F::Pouch => wide::pouch(seg, rng),
        F::ConvexPrism => wide::convex_prism(rng),
        F::StarPrism => wide::star_prism(rng),
        F::Cup => wide::cup(seg, rng),
        F::Tray => wide::tray(rng),
        F::SmallBin => wide::small_bin(rng),
        F::Lathe => wide::lathe(seg, rng),
        F::DentedHull => wide::dented_hull(seg, rng),
        F::SmallPart => wide::small_part(index, seg, rng),
        F::LargeCarton => wide::large_carton(rng),
        F::Pipe => wide::pipe(seg, rng),
        // Imported objects are read, not generated (`ObjectLibrary::new`); an empty shell
        // fails as degenerate if one ever arrives here.
        F::Imported => Shape::shell("imported", Mesh::default(), Material::plastic()),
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

/// The RNG of object `id`: its shape draws, then its surface samples.
fn object_rng(id: u32, cfg: &LibraryConfig) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(cfg.seed ^ (u64::from(id) + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

fn build_model(id: u32, family: Family, split: ObjectSplit, index: usize, cfg: &LibraryConfig) -> Result<ObjectModel> {
    let mut rng = object_rng(id, cfg);
    let shape = generate_shape(family, index, cfg.revolve_segments, &mut rng);
    model_from_shape(id, family, split, shape, &mut rng, cfg)
}

fn model_from_shape(
    id: u32,
    family: Family,
    split: ObjectSplit,
    shape: Shape,
    rng: &mut ChaCha8Rng,
    cfg: &LibraryConfig,
) -> Result<ObjectModel> {
    let name = format!("{:03}_{}", id, shape.kind);
    let degenerate = |reason: &str| SimError::DegenerateMesh { name: name.clone(), reason: reason.into() };

    let mut mesh = Mesh::default();
    let mut convex_parts = Vec::new();
    let mut part_shapes = Vec::new();
    let surfaces: &[Mesh] = match &shape.body {
        Body::Shell { surface, convex } => {
            mesh.append(surface);
            if convex.is_empty() {
                convex_parts.push(surface.vertices.clone());
            } else {
                convex_parts.extend(convex.iter().cloned());
            }
            std::slice::from_ref(surface)
        }
        Body::Parts(parts) => {
            for part in parts {
                mesh.append(part);
                convex_parts.push(part.vertices.clone());
                let pts: Vec<_> = part.vertices.iter().map(crate::math::pt_to_glam).collect();
                part_shapes.push(SharedShape::convex_hull(&pts).ok_or_else(|| degenerate("convex part"))?);
            }
            parts
        }
    };
    // Volumes, inside tests and the label rules all need closed, outward-wound surfaces.
    if let Some(k) = surfaces.iter().position(|m| !m.is_closed()) {
        return Err(degenerate(&format!("surface {k} is open or inconsistently wound")));
    }
    let ray = RayMesh::new(&mesh).ok_or_else(|| degenerate("triangle mesh rejected by parry"))?;

    // Mass properties: parts are disjoint closed meshes, so volumes add.
    let mut volume = 0.0;
    let mut moment = Vector3::zeros();
    for m in surfaces {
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
    let raw = mesh.sample_surface(n_samples, rng);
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
        for &family in config.world.families() {
            if config.world.trains_on(family) {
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
        let catalogue = config.catalogue.as_ref().map(import::Catalogue::read).transpose()?.unwrap_or_default();
        if plan.len() + catalogue.objects.len() >= usize::from(u16::MAX) {
            return Err(SimError::InvalidConfig {
                field: "library",
                reason: format!("{} objects do not fit the 16-bit label image", plan.len() + catalogue.objects.len()),
            });
        }
        use rayon::prelude::*;
        let mut objects = plan
            .par_iter()
            .enumerate()
            .map(|(id, &(family, split, index))| build_model(id as u32, family, split, index, &config).map(Arc::new))
            .collect::<Result<Vec<_>>>()?;
        let first = objects.len();
        let imported = catalogue
            .objects
            .par_iter()
            .enumerate()
            .map(|(k, o)| {
                let id = (first + k) as u32;
                model_from_shape(id, Family::Imported, o.split, import::shape(o), &mut object_rng(id, &config), &config).map(Arc::new)
            })
            .collect::<Result<Vec<_>>>()?;
        objects.extend(imported);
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
        for &f in Family::STANDARD {
            assert!(lib.objects.iter().any(|o| o.family == f), "{f:?}");
        }
        for o in &lib.objects {
            assert!(o.mass > 0.0 && o.mass < 3.0, "{} mass {}", o.name, o.mass);
            assert!(o.surface_points.len() >= 64, "{}", o.name);
            assert_eq!(o.split == ObjectSplit::Novel, !World::Standard.trains_on(o.family));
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

    fn wide() -> &'static ObjectLibrary {
        static LIB: std::sync::OnceLock<ObjectLibrary> = std::sync::OnceLock::new();
        LIB.get_or_init(|| ObjectLibrary::new(LibraryConfig::wide()).unwrap())
    }

    #[test]
    fn wide_library_has_a_thousand_distinct_shapes_in_twenty_families() {
        let lib = wide();
        assert!(lib.objects.len() >= 1000, "{}", lib.objects.len());
        let families: std::collections::HashSet<Family> = lib.objects.iter().map(|o| o.family).collect();
        assert!(families.len() >= 20, "{}", families.len());
        // Distinct: no two objects share volume and area to four significant digits.
        let signature = |o: &Arc<ObjectModel>| {
            let round = |x: f32| format!("{x:.3e}");
            (round(o.mesh.volume_and_centroid().0), round(o.mesh.area()))
        };
        let distinct: std::collections::HashSet<_> = lib.objects.iter().map(signature).collect();
        assert!(distinct.len() >= 1000, "{} distinct of {}", distinct.len(), lib.objects.len());
        // Sizes from small parts to large cartons.
        let extent = |o: &Arc<ObjectModel>| {
            let (mut lo, mut hi) = (Vector3::repeat(f32::INFINITY), Vector3::repeat(f32::NEG_INFINITY));
            for v in &o.mesh.vertices {
                lo = lo.inf(&v.coords);
                hi = hi.sup(&v.coords);
            }
            (hi - lo).max()
        };
        let smallest = lib.objects.iter().map(extent).fold(f32::INFINITY, f32::min);
        let largest = lib.objects.iter().map(extent).fold(0.0, f32::max);
        assert!(smallest <= 0.02 && largest >= 0.28, "extents {smallest} .. {largest} m");
        for o in &lib.objects {
            // Real masses: a 6 mm wooden pin weighs a fraction of a gram, a full 30 cm carton kilograms.
            assert!(o.mass > 1e-4 && o.mass < 8.0, "{} mass {}", o.name, o.mass);
            // Two-part small parts lose the samples on their shared face.
            assert!(o.surface_points.len() >= 40, "{} {}", o.name, o.surface_points.len());
        }
        for g in [GripperClass::Parallel, GripperClass::Vacuum] {
            assert!(lib.objects.iter().filter(|o| o.gripper == g).count() > 100, "{g:?}");
        }
    }

    #[test]
    fn wide_novel_split_holds_only_families_never_trained_on() {
        let lib = wide();
        let families_of =
            |split| lib.objects.iter().filter(|o| o.split == split).map(|o| o.family).collect::<std::collections::HashSet<_>>();
        let (seen, similar, novel) = (families_of(ObjectSplit::Seen), families_of(ObjectSplit::Similar), families_of(ObjectSplit::Novel));
        assert_eq!(seen, similar);
        assert!(novel.len() >= 5 && seen.is_disjoint(&novel), "{novel:?}");
        assert_eq!(seen.len() + novel.len(), Family::ALL.len());
        for family in novel {
            assert!(!World::Wide.trains_on(family));
        }
    }

    #[test]
    fn wide_meshes_are_closed_outward_and_match_their_physics_pieces() {
        let lib = wide();
        // Families whose physics pieces are the solid itself (touching convex parts, the star
        // prism's fan); the others use the hull of their shell, which encloses it.
        let exact = |f: Family| {
            use Family as F;
            !matches!(f, F::Revolved | F::Torus | F::Cup | F::Lathe | F::DentedHull | F::Pipe | F::IrregularHull | F::Cylinder | F::Sphere)
        };
        let mut hits = 0;
        for o in &lib.objects {
            assert!(o.mesh.is_closed(), "{} is not a closed, consistently wound surface", o.name);
            let (volume, _) = o.mesh.volume_and_centroid();
            assert!(volume > 0.0, "{} volume {volume}", o.name);
            // Outward: a ray from outside along -z hits a front face (off the poles' vertices).
            let top = Point3::new(o.center_of_mass.x + 1.3e-3, o.center_of_mass.y + 0.7e-3, 1.0);
            if let Some(hit) = o.ray.cast(&top, &-Vector3::z(), 2.0) {
                assert!(hit.front_facing, "{}", o.name);
                hits += 1;
            }
            let pieces: f32 = o.convex_parts.iter().map(|p| Mesh::convex_hull(p).volume_and_centroid().0).sum();
            assert!(pieces >= volume * 0.999, "{}: physics {pieces} < mesh {volume}", o.name);
            if exact(o.family) {
                assert!((pieces - volume).abs() <= 0.01 * volume, "{}: physics {pieces} vs mesh {volume}", o.name);
            }
        }
        // The winding check above is no check unless the rays mostly hit.
        assert!(hits * 10 >= lib.objects.len() * 9, "{hits} of {} rays hit", lib.objects.len());
    }

    #[test]
    fn wide_library_is_deterministic_and_keeps_the_standard_one() {
        let again = ObjectLibrary::new(LibraryConfig::wide()).unwrap();
        for (x, y) in wide().objects.iter().zip(&again.objects) {
            assert_eq!(x.mesh.vertices, y.mesh.vertices);
            assert_eq!(x.surface_points, y.surface_points);
            assert_eq!(x.material, y.material);
        }
        // A dataset.json written before the wide world (no `world` field) is the standard one.
        let mut old = serde_json::to_value(LibraryConfig::default()).unwrap();
        old.as_object_mut().unwrap().remove("world");
        let read: LibraryConfig = serde_json::from_value(old).unwrap();
        assert_eq!(read.world, World::Standard);
    }
}
