//! A user's own items as library objects: meshes read from OBJ, STL or PLY files, scaled to
//! metres, checked closed, centred, decomposed into convex pieces for the physics (parry's
//! V-HACD), and written as a catalogue a dataset's library can name.
use super::{ObjectSplit, shape::Body, shape::Shape};
use crate::error::{Result, SimError};
use crate::materials::Material;
use crate::mesh::Mesh;
use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The catalogue's file inside its directory.
pub const CATALOGUE_FILE: &str = "catalogue.json";
/// The optional manifest inside an import directory.
pub const MANIFEST_FILE: &str = "manifest.json";
/// A mesh whose hull is within this fraction of its volume is taken as convex (one piece).
const CONVEX_VOLUME_TOLERANCE: f32 = 0.01;
/// Positions closer than this after scaling are one vertex (STL and OBJ exports repeat
/// vertices per face), m.
const WELD_DISTANCE: f32 = 1e-6;

/// How the files of an import directory become objects: defaults and per-file overrides,
/// read from `manifest.json` (all fields optional).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    #[serde(default)]
    pub defaults: ImportOptions,
    /// File name → its options (fields left out take the defaults').
    #[serde(default)]
    pub files: BTreeMap<String, ImportOptions>,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImportOptions {
    /// File units → metres (0.001 for millimetres; default 1).
    pub scale: Option<f32>,
    /// A material preset's name (`Material::preset`; default plastic) ...
    pub material: Option<String>,
    /// ... or its properties, which take precedence.
    pub friction: Option<f32>,
    pub porosity: Option<f32>,
    pub density: Option<f32>,
    /// Benchmark split (default seen: the object is trained on).
    pub split: Option<ObjectSplit>,
}

impl ImportOptions {
    fn over(&self, defaults: &ImportOptions) -> ImportOptions {
        ImportOptions {
            scale: self.scale.or(defaults.scale),
            material: self.material.clone().or_else(|| defaults.material.clone()),
            friction: self.friction.or(defaults.friction),
            porosity: self.porosity.or(defaults.porosity),
            density: self.density.or(defaults.density),
            split: self.split.or(defaults.split),
        }
    }

    fn material(&self, file: &Path) -> Result<Material> {
        let bad = |reason: String| SimError::InvalidConfig { field: "material", reason: format!("{}: {reason}", file.display()) };
        let name = self.material.as_deref().unwrap_or("plastic");
        let mut m = Material::preset(name).ok_or_else(|| bad(format!("no material preset `{name}` ({})", Material::PRESETS.join(", "))))?;
        m.friction = self.friction.unwrap_or(m.friction);
        m.porosity = self.porosity.unwrap_or(m.porosity);
        m.density = self.density.unwrap_or(m.density);
        let positive = |x: f32| x > 0.0 && x.is_finite();
        let valid = positive(m.friction) && (0.0..=1.0).contains(&m.porosity) && positive(m.density);
        if !valid {
            return Err(bad(format!("friction {} must be > 0, porosity {} in [0, 1], density {} > 0", m.friction, m.porosity, m.density)));
        }
        Ok(m)
    }
}

/// One imported item, as stored in the catalogue.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CatalogueObject {
    /// The file stem.
    pub name: String,
    /// The file it came from, relative to the import directory.
    pub source: String,
    pub material: Material,
    pub split: ObjectSplit,
    /// Closed, outward-wound surface in metres, centred on its bounding box.
    pub mesh: Mesh,
    /// Convex pieces for the physics (one piece, the mesh itself, when it is convex).
    pub convex_parts: Vec<Vec<Point3<f32>>>,
}

/// The imported items of one directory.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Catalogue {
    pub objects: Vec<CatalogueObject>,
}

/// A catalogue named by a library: where it is (absolute, so a dataset reads it from any
/// working directory) and the digest of its file, so a dataset made with it refuses to
/// resume on a changed one.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CatalogueRef {
    pub path: PathBuf,
    pub sha256: String,
}

impl Catalogue {
    /// Imports every `.obj`, `.stl` and `.ply` file of `dir` (sorted by name), with
    /// `dir/manifest.json` when present.
    pub fn import_dir(dir: &Path) -> Result<Catalogue> {
        let manifest_path = dir.join(MANIFEST_FILE);
        let manifest: Manifest = if manifest_path.exists() { crate::io::read_json(&manifest_path)? } else { Manifest::default() };
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| SimError::io(dir, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| MeshFormat::of(p).is_some())
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(SimError::InvalidConfig { field: "import", reason: format!("{} holds no .obj, .stl or .ply file", dir.display()) });
        }
        let known: Vec<String> = files.iter().filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned())).collect();
        if let Some(unknown) = manifest.files.keys().find(|k| !known.contains(k)) {
            return Err(SimError::format(&manifest_path, format!("`{unknown}` is not a mesh file of the directory")));
        }
        let objects = files
            .iter()
            .map(|path| {
                let file = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
                let options = manifest.files.get(&file).cloned().unwrap_or_default().over(&manifest.defaults);
                import_file(path, &file, &options)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Catalogue { objects })
    }

    /// Writes `dir/catalogue.json` and returns the reference a library stores.
    pub fn write(&self, dir: &Path) -> Result<CatalogueRef> {
        let path = dir.join(CATALOGUE_FILE);
        crate::io::write_json_atomic(&path, self)?;
        Self::reference(dir)
    }

    /// Reads the catalogue `r` names, refusing one whose file changed since.
    pub fn read(r: &CatalogueRef) -> Result<Catalogue> {
        let path = r.path.join(CATALOGUE_FILE);
        let bytes = std::fs::read(&path).map_err(|e| SimError::io(&path, e))?;
        let found = digest(&bytes);
        if found != r.sha256 {
            return Err(SimError::format(path, format!("sha256 {found}, the library was made with {}", r.sha256)));
        }
        serde_json::from_slice(&bytes).map_err(|e| SimError::format(&path, e.to_string()))
    }

    /// The reference to the catalogue written in `dir`.
    pub fn reference(dir: &Path) -> Result<CatalogueRef> {
        let path = std::fs::canonicalize(dir).map_err(|e| SimError::io(dir, e))?;
        let file = path.join(CATALOGUE_FILE);
        let sha256 = digest(&std::fs::read(&file).map_err(|e| SimError::io(&file, e))?);
        Ok(CatalogueRef { path, sha256 })
    }
}

fn digest(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// The shape a catalogue object builds in the library.
pub(super) fn shape(o: &CatalogueObject) -> Shape {
    Shape {
        kind: o.name.clone(),
        body: Body::Shell { surface: o.mesh.clone(), convex: o.convex_parts.clone() },
        material: o.material.clone(),
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum MeshFormat {
    Obj,
    Stl,
    Ply,
}

impl MeshFormat {
    fn of(path: &Path) -> Option<MeshFormat> {
        match path.extension()?.to_str()?.to_ascii_lowercase().as_str() {
            "obj" => Some(MeshFormat::Obj),
            "stl" => Some(MeshFormat::Stl),
            "ply" => Some(MeshFormat::Ply),
            _ => None,
        }
    }
}

/// The triangles of a mesh file, in the file's units.
pub fn read_mesh_file(path: &Path) -> Result<Mesh> {
    let bad = |reason: String| SimError::format(path, reason);
    let bytes = std::fs::read(path).map_err(|e| SimError::io(path, e))?;
    let (vertices, triangles): (Vec<Point3<f32>>, Vec<[u32; 3]>) = match MeshFormat::of(path) {
        Some(MeshFormat::Obj) => {
            let options = tobj::LoadOptions { triangulate: true, single_index: true, ..Default::default() };
            let (models, _) = tobj::load_obj_buf(&mut std::io::Cursor::new(&bytes), &options, |_| Ok(Default::default()))
                .map_err(|e| bad(format!("OBJ: {e}")))?;
            let mut mesh = Mesh::default();
            for m in &models {
                let part = Mesh {
                    vertices: m.mesh.positions.chunks_exact(3).map(|c| Point3::new(c[0], c[1], c[2])).collect(),
                    triangles: m.mesh.indices.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
                };
                mesh.append(&part);
            }
            (mesh.vertices, mesh.triangles)
        }
        Some(MeshFormat::Stl) => {
            let stl = stl_io::read_stl(&mut std::io::Cursor::new(&bytes)).map_err(|e| bad(format!("STL: {e}")))?;
            let vertices = stl.vertices.iter().map(|v| Point3::new(v.0[0], v.0[1], v.0[2])).collect();
            let triangles = stl.faces.iter().map(|f| f.vertices.map(|i| i as u32)).collect();
            (vertices, triangles)
        }
        Some(MeshFormat::Ply) => {
            let (points, triangles) = multigrasp_geometry::io::read_ply_mesh(&bytes).map_err(|e| bad(e.to_string()))?;
            (points.into_iter().map(Point3::from).collect(), triangles)
        }
        None => return Err(bad("not an .obj, .stl or .ply file".into())),
    };
    if let Some(i) = triangles.iter().flatten().find(|&&i| i as usize >= vertices.len()) {
        return Err(bad(format!("triangle index {i} past the {} vertices", vertices.len())));
    }
    if vertices.iter().any(|v| !v.coords.iter().all(|c| c.is_finite())) {
        return Err(bad("a vertex has a non-finite coordinate".into()));
    }
    Ok(Mesh { vertices, triangles })
}

fn import_file(path: &Path, file: &str, options: &ImportOptions) -> Result<CatalogueObject> {
    let name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let bad = |reason: String| SimError::DegenerateMesh { name: file.to_string(), reason };
    let scale = options.scale.unwrap_or(1.0);
    if !(scale > 0.0 && scale.is_finite()) {
        return Err(SimError::InvalidConfig { field: "scale", reason: format!("{file}: must be positive, got {scale}") });
    }
    let material = options.material(path)?;
    let raw = read_mesh_file(path)?;
    let mut mesh =
        weld(&Mesh { vertices: raw.vertices.iter().map(|v| Point3::from(v.coords * scale)).collect(), triangles: raw.triangles });
    if mesh.triangles.len() < 4 {
        return Err(bad(format!("{} triangles: not a solid", mesh.triangles.len())));
    }
    if !mesh.is_closed() {
        return Err(bad("the surface is open or inconsistently wound (every edge must join two triangles traversing it in opposite directions); close its holes before importing".into()));
    }
    let (volume, _) = mesh.volume_and_centroid();
    if volume < 0.0 {
        // Wound inward: flip every triangle.
        for t in &mut mesh.triangles {
            t.swap(1, 2);
        }
    }
    let (lo, hi) = bounds(&mesh.vertices);
    let extent = (hi - lo).max();
    if !(0.005..=0.6).contains(&extent) {
        return Err(bad(format!("{:.4} m across after scaling by {scale}: objects must be 5 mm to 60 cm (is `scale` set?)", extent)));
    }
    let centre = (lo + hi) / 2.0;
    for v in &mut mesh.vertices {
        *v -= centre;
    }
    let convex_parts = convex_pieces(&mesh);
    Ok(CatalogueObject { name, source: file.to_string(), material, split: options.split.unwrap_or(ObjectSplit::Seen), mesh, convex_parts })
}

fn bounds(points: &[Point3<f32>]) -> (Vector3<f32>, Vector3<f32>) {
    points
        .iter()
        .fold((Vector3::repeat(f32::INFINITY), Vector3::repeat(f32::NEG_INFINITY)), |(lo, hi), p| (lo.inf(&p.coords), hi.sup(&p.coords)))
}

/// Merges vertices within `WELD_DISTANCE` (on a grid of that pitch, so the result does not
/// depend on the vertex order) and drops triangles that collapse.
fn weld(mesh: &Mesh) -> Mesh {
    let mut index: std::collections::HashMap<[i64; 3], u32> = std::collections::HashMap::new();
    let mut vertices = Vec::new();
    let remap: Vec<u32> = mesh
        .vertices
        .iter()
        .map(|v| {
            let key = [0, 1, 2].map(|k| (v[k] / WELD_DISTANCE).round() as i64);
            *index.entry(key).or_insert_with(|| {
                vertices.push(*v);
                (vertices.len() - 1) as u32
            })
        })
        .collect();
    let triangles =
        mesh.triangles.iter().map(|t| t.map(|i| remap[i as usize])).filter(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2]).collect();
    Mesh { vertices, triangles }
}

/// The mesh itself when convex, else parry's V-HACD pieces.
fn convex_pieces(mesh: &Mesh) -> Vec<Vec<Point3<f32>>> {
    let (volume, _) = mesh.volume_and_centroid();
    let (hull, _) = Mesh::convex_hull(&mesh.vertices).volume_and_centroid();
    if hull <= volume * (1.0 + CONVEX_VOLUME_TOLERANCE) {
        return vec![mesh.vertices.clone()];
    }
    use rapier3d::parry::transformation::vhacd::{VHACD, VHACDParameters};
    let points: Vec<_> = mesh.vertices.iter().map(crate::math::pt_to_glam).collect();
    let decomposition = VHACD::decompose(&VHACDParameters::default(), &points, &mesh.triangles, true);
    let pieces: Vec<Vec<Point3<f32>>> = decomposition
        .compute_exact_convex_hulls(&points, &mesh.triangles)
        .into_iter()
        .map(|(v, _)| v.into_iter().map(crate::math::pt_from_glam).collect::<Vec<_>>())
        .filter(|v: &Vec<Point3<f32>>| v.len() >= 4)
        .collect();
    if pieces.is_empty() { vec![mesh.vertices.clone()] } else { pieces }
}
