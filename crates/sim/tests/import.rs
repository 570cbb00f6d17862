//! `objects import` on small meshes written here: STL (an unwelded triangle soup in
//! millimetres), OBJ (a non-convex L), PLY (an inward-wound box); refusals of open surfaces
//! and changed catalogues; imported objects in a library, a settled scene and labels.
use multigrasp_sim::labels::{LabelConfig, compute_object_labels};
use multigrasp_sim::objects::import::{CATALOGUE_FILE, Catalogue};
use multigrasp_sim::objects::{Family, LibraryConfig, ObjectLibrary, ObjectSplit};
use multigrasp_sim::scene::{Scene, SceneConfig};
use std::path::Path;

/// Corners and outward triangles of an axis-aligned box.
fn cuboid(lo: [f32; 3], hi: [f32; 3]) -> (Vec<[f32; 3]>, Vec<[usize; 3]>) {
    let v = (0..8)
        .map(|i| [if i & 1 == 0 { lo[0] } else { hi[0] }, if i & 2 == 0 { lo[1] } else { hi[1] }, if i & 4 == 0 { lo[2] } else { hi[2] }])
        .collect();
    let t = vec![
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6],
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7],
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5],
    ];
    (v, t)
}

fn ascii_stl(path: &Path, (v, t): &(Vec<[f32; 3]>, Vec<[usize; 3]>)) {
    let mut s = String::from("solid cube\n");
    for tri in t {
        s += "facet normal 0 0 0\nouter loop\n";
        for &i in tri {
            s += &format!("vertex {} {} {}\n", v[i][0], v[i][1], v[i][2]);
        }
        s += "endloop\nendfacet\n";
    }
    s += "endsolid cube\n";
    std::fs::write(path, s).unwrap();
}

/// An L of two touching boxes as one closed OBJ surface: the shared face's quad is split
/// where the boxes meet, so it is written as the union's outline.
fn l_shape_obj(path: &Path) {
    // The L's profile in x-z (counter-clockwise seen from -y), extruded along y 0..20 mm.
    let profile = [[0.0, 0.0], [60.0, 0.0], [60.0, 15.0], [15.0, 15.0], [15.0, 50.0], [0.0, 50.0]];
    let mut s = String::new();
    for y in [0.0, 20.0] {
        for p in &profile {
            s += &format!("v {} {} {}\n", p[0], y, p[1]);
        }
    }
    let n = profile.len();
    // Caps as convex pieces of the concave L: (0,1,2,3) and (0,3,4,5).
    for quad in [[0, 1, 2, 3], [0, 3, 4, 5]] {
        // y = 0 faces -y: wound clockwise seen from +y.
        s += &format!("f {} {} {} {}\n", quad[0] + 1, quad[1] + 1, quad[2] + 1, quad[3] + 1);
        s += &format!("f {} {} {} {}\n", quad[3] + n + 1, quad[2] + n + 1, quad[1] + n + 1, quad[0] + n + 1);
    }
    for i in 0..n {
        let j = (i + 1) % n;
        s += &format!("f {} {} {} {}\n", i + 1, i + n + 1, j + n + 1, j + 1);
    }
    std::fs::write(path, s).unwrap();
}

fn ascii_ply(path: &Path, (v, t): &(Vec<[f32; 3]>, Vec<[usize; 3]>)) {
    let mut s = format!("ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n", v.len());
    s += &format!("element face {}\nproperty list uchar int vertex_indices\nend_header\n", t.len());
    for p in v {
        s += &format!("{} {} {}\n", p[0], p[1], p[2]);
    }
    for tri in t {
        // Inward: the importer must flip it.
        s += &format!("3 {} {} {}\n", tri[0], tri[2], tri[1]);
    }
    std::fs::write(path, s).unwrap();
}

fn import_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    ascii_stl(&dir.path().join("cube.stl"), &cuboid([0.0; 3], [20.0; 3]));
    l_shape_obj(&dir.path().join("bracket.obj"));
    ascii_ply(&dir.path().join("block.ply"), &cuboid([-0.03, -0.02, -0.01], [0.03, 0.02, 0.01]));
    let manifest = r#"{
        "defaults": { "scale": 0.001, "material": "plastic" },
        "files": {
            "cube.stl": { "material": "steel" },
            "bracket.obj": { "split": "novel", "friction": 0.6 },
            "block.ply": { "scale": 1.0, "material": "cardboard", "split": "similar" }
        }
    }"#;
    std::fs::write(dir.path().join("manifest.json"), manifest).unwrap();
    dir
}

#[test]
fn meshes_of_three_formats_import_with_their_manifest() {
    let dir = import_dir();
    let catalogue = Catalogue::import_dir(dir.path()).unwrap();
    let names: Vec<&str> = catalogue.objects.iter().map(|o| o.name.as_str()).collect();
    assert_eq!(names, ["block", "bracket", "cube"]);
    let [block, bracket, cube] = [0, 1, 2].map(|i| &catalogue.objects[i]);
    // STL: 8 welded corners of a 2 cm steel cube, convex, one physics piece.
    assert_eq!(cube.mesh.vertices.len(), 8);
    assert_eq!(cube.convex_parts.len(), 1);
    assert_eq!((cube.material.name.as_str(), cube.split), ("steel", ObjectSplit::Seen));
    let (v, c) = cube.mesh.volume_and_centroid();
    assert!((v - 8e-6).abs() < 1e-9 && c.coords.norm() < 1e-6, "{v} {c}");
    // PLY: wound inward in the file, outward after import; metres as given.
    let (v, _) = block.mesh.volume_and_centroid();
    assert!((v - 0.06 * 0.04 * 0.02).abs() < 1e-8, "{v}");
    assert_eq!((block.material.name.as_str(), block.split), ("cardboard", ObjectSplit::Similar));
    // OBJ: the L is concave: several convex pieces that cover it.
    assert!(bracket.convex_parts.len() >= 2, "{} pieces", bracket.convex_parts.len());
    assert_eq!((bracket.material.friction, bracket.split), (0.6, ObjectSplit::Novel));
}

#[test]
fn open_surfaces_unknown_files_and_bad_materials_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let (v, mut t) = cuboid([0.0; 3], [0.02; 3]);
    t.pop();
    ascii_stl(&dir.path().join("open.stl"), &(v, t));
    let err = Catalogue::import_dir(dir.path()).unwrap_err().to_string();
    assert!(err.contains("open.stl") && err.contains("open"), "{err}");

    let dir = tempfile::tempdir().unwrap();
    ascii_stl(&dir.path().join("cube.stl"), &cuboid([0.0; 3], [0.02; 3]));
    std::fs::write(dir.path().join("manifest.json"), r#"{"files": {"other.stl": {}}}"#).unwrap();
    let err = Catalogue::import_dir(dir.path()).unwrap_err().to_string();
    assert!(err.contains("other.stl"), "{err}");
    std::fs::write(dir.path().join("manifest.json"), r#"{"defaults": {"material": "unobtainium"}}"#).unwrap();
    let err = Catalogue::import_dir(dir.path()).unwrap_err().to_string();
    assert!(err.contains("unobtainium") && err.contains("cube.stl"), "{err}");
    // Millimetres without a scale: 20 m across.
    std::fs::remove_file(dir.path().join("manifest.json")).unwrap();
    ascii_stl(&dir.path().join("cube.stl"), &cuboid([0.0; 3], [20.0; 3]));
    let err = Catalogue::import_dir(dir.path()).unwrap_err().to_string();
    assert!(err.contains("scale"), "{err}");
}

#[test]
fn imported_objects_join_the_library_settle_and_get_labels() {
    let dir = import_dir();
    let out = tempfile::tempdir().unwrap();
    let reference = Catalogue::import_dir(dir.path()).unwrap().write(out.path()).unwrap();
    let config = LibraryConfig { catalogue: Some(reference.clone()), ..LibraryConfig::default() };
    let lib = ObjectLibrary::new(config.clone()).unwrap();
    let standard = ObjectLibrary::standard().unwrap();
    assert_eq!(lib.objects.len(), standard.objects.len() + 3);
    let imported: Vec<_> = lib.objects.iter().filter(|o| o.family == Family::Imported).collect();
    assert_eq!(imported.iter().map(|o| o.id as usize).collect::<Vec<_>>(), (standard.objects.len()..lib.objects.len()).collect::<Vec<_>>());
    let cube = imported.iter().find(|o| o.name.ends_with("_cube")).unwrap();
    assert!((cube.mass - 8e-6 * 7850.0).abs() < 1e-4, "{}", cube.mass);
    assert!(lib.ids_in(ObjectSplit::Novel).iter().any(|&id| lib.objects[id as usize].name.ends_with("_bracket")));

    let ids: Vec<u32> = imported.iter().map(|o| o.id).chain([0, 10]).collect();
    let scene = Scene::generate_with(&lib, &ids, &SceneConfig::default(), 3).unwrap();
    assert_eq!(scene.objects.len(), ids.len());
    assert!(scene.max_penetration() < 0.005, "{}", scene.max_penetration());
    for o in &scene.objects {
        let low = o.model.surface_points.iter().map(|&p| (o.pose * nalgebra::Point3::from(p)).z).fold(f32::MAX, f32::min);
        assert!(low > -0.005 && low < 0.2, "{} low {low}", o.model.name);
    }
    let labels = compute_object_labels(cube, &LabelConfig::coarse());
    assert!(labels.scores.iter().any(|&s| s > 0), "a 2 cm cube has force-closed grasps");

    // A catalogue changed after the library named it is refused.
    let path = out.path().join(CATALOGUE_FILE);
    let text = std::fs::read_to_string(&path).unwrap().replacen("steel", "metal", 1);
    std::fs::write(&path, text).unwrap();
    let err = ObjectLibrary::new(config).unwrap_err().to_string();
    assert!(err.contains("sha256"), "{err}");
}
