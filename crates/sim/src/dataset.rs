//! The dataset on disk, modelled on GraspNet-1Billion (layout in the crate README):
//! generation (parallel, resumable) and reading back.
use crate::camera::{CameraIntrinsics, CameraKind, CameraNoiseModel, CameraPlacement, render};
use crate::error::{Result, SimError};
use crate::io::{
    packbits, read_json, read_npy, read_png_grey, unpackbits, write_json, write_json_atomic, write_npy, write_ply, write_png_u8,
    write_png_u16,
};
use crate::labels::{LabelConfig, ObjectLabels, compute_frame_labels, compute_object_labels, compute_scene_labels};
use crate::objects::{LibraryConfig, ObjectInfo, ObjectLibrary, ObjectModel};
use crate::scene::{Scene, SceneConfig, SceneObject, SceneSplit};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use nalgebra::{Isometry3, Matrix4, Point3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Bumped when the layout changes.
pub const FORMAT_VERSION: u32 = 1;
/// Depth PNG units per metre (GraspNet `factor_depth`).
pub const FACTOR_DEPTH: f32 = 1000.0;

/// Everything that determines a dataset; stored as `dataset.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct DatasetConfig {
    pub seed: u64,
    pub library: LibraryConfig,
    pub scene: SceneConfig,
    pub labels: LabelConfig,
    pub cameras: Vec<CameraKind>,
    pub views_per_scene: usize,
    pub noise: CameraNoiseModel,
    pub placement: CameraPlacement,
}

impl Default for DatasetConfig {
    fn default() -> Self {
        DatasetConfig {
            seed: 0,
            library: LibraryConfig::default(),
            scene: SceneConfig::default(),
            labels: LabelConfig::default(),
            cameras: vec![CameraKind::Realsense640x360],
            views_per_scene: 4,
            noise: CameraNoiseModel::default(),
            placement: CameraPlacement::default(),
        }
    }
}

impl DatasetConfig {
    /// A preview dataset for smoke tests and trying the pipeline in seconds: one object per
    /// family and split, 4–5 objects per scene, one view, the coarse label grid.
    pub fn preview() -> Self {
        DatasetConfig {
            library: LibraryConfig { seen_per_family: 1, similar_per_family: 1, novel_per_family: 1, ..LibraryConfig::default() },
            scene: SceneConfig { min_objects: 4, max_objects: 5, ..SceneConfig::default() },
            labels: LabelConfig::coarse(),
            views_per_scene: 1,
            ..DatasetConfig::default()
        }
    }
}

/// First scene id of each split: train 0…, test_seen 1000…, test_similar 2000…, test_novel 3000….
pub fn scene_id(split: SceneSplit, index: u32) -> u32 {
    let base = match split {
        SceneSplit::Train => 0,
        SceneSplit::TestSeen => 1000,
        SceneSplit::TestSimilar => 2000,
        SceneSplit::TestNovel => 3000,
    };
    base + index
}

pub fn split_of(scene_id: u32) -> Option<SceneSplit> {
    match scene_id / 1000 {
        0 => Some(SceneSplit::Train),
        1 => Some(SceneSplit::TestSeen),
        2 => Some(SceneSplit::TestSimilar),
        3 => Some(SceneSplit::TestNovel),
        _ => None,
    }
}

fn to_mat(iso: &Isometry3<f32>) -> [[f32; 4]; 4] {
    let m = iso.to_homogeneous();
    let mut out = [[0.0; 4]; 4];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = m[(i, j)];
        }
    }
    out
}

fn from_mat(m: &[[f32; 4]; 4]) -> Isometry3<f32> {
    let mat = Matrix4::from_fn(|i, j| m[i][j]);
    let r = nalgebra::Rotation3::from_matrix(&mat.fixed_view::<3, 3>(0, 0).into_owned());
    Isometry3::from_parts(nalgebra::Translation3::new(m[0][3], m[1][3], m[2][3]), nalgebra::UnitQuaternion::from_rotation_matrix(&r))
}

/// One object instance of `scene.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ObjectRecord {
    pub instance: usize,
    pub object_id: u32,
    pub name: String,
    /// Object → world (table frame, z up, table top z = 0), 4×4 row-major.
    pub pose: [[f32; 4]; 4],
}

/// `scenes/scene_XXXX/scene.json`, written last: its presence marks the scene finished.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SceneRecord {
    pub format: u32,
    pub scene_id: u32,
    pub split: SceneSplit,
    pub seed: u64,
    pub objects: Vec<ObjectRecord>,
    pub cameras: Vec<CameraKind>,
    pub views: usize,
}

/// `<camera>/meta/VVVV.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FrameMeta {
    pub camera: CameraKind,
    pub intrinsics: CameraIntrinsics,
    pub factor_depth: f32,
    /// Camera → world, 4×4 row-major (OpenCV camera axes).
    pub camera_pose: [[f32; 4]; 4],
    /// Library ids of the scene's objects, in `scene.json` order (label PNG value = id + 1).
    pub object_ids: Vec<u32>,
    /// Object → camera poses, same order.
    pub object_poses: Vec<[[f32; 4]; 4]>,
}

fn object_dir(root: &Path, model: &ObjectModel) -> PathBuf {
    root.join("models").join(&model.name)
}

pub fn scene_dir(root: &Path, scene_id: u32) -> PathBuf {
    root.join("scenes").join(format!("scene_{scene_id:04}"))
}

fn write_object_labels(dir: &Path, l: &ObjectLabels) -> Result<()> {
    let p = l.points.len() as u64;
    let (v, a, d) = (l.num_views as u64, l.num_angles as u64, l.num_depths as u64);
    let flat = |pts: &[Point3<f32>]| pts.iter().flat_map(|p| [p.x, p.y, p.z]).collect::<Vec<f32>>();
    write_npy(&dir.join("parallel_points.npy"), &[p, 3], &flat(&l.points))?;
    write_npy(&dir.join("parallel_scores.npy"), &[p, v, a, d], &l.scores)?;
    write_npy(&dir.join("parallel_widths.npy"), &[p, v, a, d], &l.widths)?;
    let q = l.vacuum_points.len() as u64;
    write_npy(&dir.join("vacuum_points.npy"), &[q, 3], &flat(&l.vacuum_points))?;
    let normals: Vec<f32> = l.vacuum_normals.iter().flat_map(|n| [n.x, n.y, n.z]).collect();
    write_npy(&dir.join("vacuum_normals.npy"), &[q, 3], &normals)?;
    write_npy(&dir.join("vacuum_seal.npy"), &[q], &l.seal)
}

fn read_object_labels(dir: &Path, object_id: u32) -> Result<ObjectLabels> {
    let pts = |name: &str| -> Result<Vec<Point3<f32>>> {
        let path = dir.join(name);
        let (shape, data) = read_npy::<f32>(&path)?;
        if shape.len() != 2 || shape[1] != 3 {
            return Err(SimError::format(path, format!("expected (N, 3), found {shape:?}")));
        }
        Ok(data.chunks_exact(3).map(|c| Point3::new(c[0], c[1], c[2])).collect())
    };
    let points = pts("parallel_points.npy")?;
    let scores_path = dir.join("parallel_scores.npy");
    let (shape, scores) = read_npy::<u8>(&scores_path)?;
    if shape.len() != 4 || shape[0] as usize != points.len() {
        return Err(SimError::format(scores_path, format!("unexpected shape {shape:?}")));
    }
    let (_, widths) = read_npy::<f32>(&dir.join("parallel_widths.npy"))?;
    let vacuum_points = pts("vacuum_points.npy")?;
    let vacuum_normals = pts("vacuum_normals.npy")?.into_iter().map(|p| p.coords).collect::<Vec<Vector3<f32>>>();
    let (_, seal) = read_npy::<f32>(&dir.join("vacuum_seal.npy"))?;
    if widths.len() != scores.len() || seal.len() != vacuum_points.len() || vacuum_normals.len() != vacuum_points.len() {
        return Err(SimError::format(dir, "label arrays disagree in length"));
    }
    Ok(ObjectLabels {
        object_id,
        num_views: shape[1] as usize,
        num_angles: shape[2] as usize,
        num_depths: shape[3] as usize,
        points,
        scores,
        widths,
        vacuum_points,
        vacuum_normals,
        seal,
    })
}

fn bar(multi: &MultiProgress, len: u64, msg: &'static str) -> ProgressBar {
    let pb = multi.add(ProgressBar::new(len));
    if let Ok(style) = ProgressStyle::with_template("{msg:>16} [{elapsed_precise}] {wide_bar} {pos}/{len} (eta {eta})") {
        pb.set_style(style);
    }
    pb.set_message(msg);
    pb
}

/// Writes (or resumes) a dataset under `root`.
pub struct DatasetWriter {
    root: PathBuf,
    config: DatasetConfig,
    library: ObjectLibrary,
    object_labels: HashMap<u32, ObjectLabels>,
    progress: MultiProgress,
}

/// What `generate` did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct GenerationReport {
    pub generated: usize,
    pub skipped: usize,
    pub object_labels_computed: usize,
    pub seconds: f64,
}

impl DatasetWriter {
    /// Opens `root` for writing. An existing dataset must have been made with the same
    /// configuration (so a resumed run never mixes two). Object models and their labels are
    /// written (or loaded when already there) now.
    pub fn create(root: &Path, config: DatasetConfig, show_progress: bool) -> Result<(Self, usize)> {
        config.scene.validate()?;
        if config.cameras.is_empty() || config.views_per_scene == 0 {
            return Err(SimError::InvalidConfig { field: "cameras", reason: "need at least one camera and one view".into() });
        }
        let cfg_path = root.join("dataset.json");
        if cfg_path.exists() {
            // Compare after a typed round trip so f32 → decimal → f64 rounding does not differ.
            let existing: DatasetConfig = read_json(&cfg_path)?;
            let existing = serde_json::to_value(&existing).map_err(|e| SimError::format(&cfg_path, e.to_string()))?;
            let wanted = serde_json::to_value(&config).map_err(|e| SimError::format(&cfg_path, e.to_string()))?;
            if existing != wanted {
                return Err(SimError::InvalidConfig {
                    field: "dataset.json",
                    reason: format!("{} holds a dataset made with another configuration", root.display()),
                });
            }
        } else {
            write_json(&cfg_path, &config)?;
        }
        let library = ObjectLibrary::new(config.library.clone())?;
        let infos: Vec<ObjectInfo> = library.objects.iter().map(|o| o.info()).collect();
        write_json(&root.join("models").join("objects.json"), &infos)?;
        let progress =
            MultiProgress::with_draw_target(if show_progress { ProgressDrawTarget::stderr() } else { ProgressDrawTarget::hidden() });
        let pb = bar(&progress, library.objects.len() as u64, "object labels");
        let computed = std::sync::atomic::AtomicUsize::new(0);
        let object_labels = library
            .objects
            .par_iter()
            .map(|o| {
                let dir = object_dir(root, o);
                let done = dir.join("labels.json");
                let labels = if done.exists() {
                    read_object_labels(&dir, o.id)?
                } else {
                    write_ply(&dir.join("mesh.ply"), &o.mesh)?;
                    let l = compute_object_labels(o, &config.labels);
                    write_object_labels(&dir, &l)?;
                    write_json_atomic(&done, &o.info())?;
                    computed.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    l
                };
                pb.inc(1);
                Ok((o.id, labels))
            })
            .collect::<Result<HashMap<_, _>>>()?;
        pb.finish();
        let computed = computed.into_inner();
        Ok((DatasetWriter { root: root.to_path_buf(), config, library, object_labels, progress }, computed))
    }

    pub fn library(&self) -> &ObjectLibrary {
        &self.library
    }

    fn scene_seed(&self, id: u32) -> u64 {
        self.config.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (u64::from(id) + 1).wrapping_mul(0xD1B5_4A32_D192_ED03)
    }

    /// Generates one scene unless it is already finished. Returns whether it was generated.
    pub fn generate_scene(&self, split: SceneSplit, index: u32) -> Result<bool> {
        let id = scene_id(split, index);
        let dir = scene_dir(&self.root, id);
        let marker = dir.join("scene.json");
        if marker.exists() {
            return Ok(false);
        }
        let seed = self.scene_seed(id);
        let scene = Scene::generate(&self.library, split, &self.config.scene, seed)?;
        let get = |oid: u32| self.object_labels.get(&oid);
        let sl = compute_scene_labels(&scene, &get, &self.config.labels);
        let ld = dir.join("labels");
        let lc = &self.config.labels;
        let ad = (lc.num_angles * lc.depths.len()) as u64;
        for inst in &sl.instances {
            let obj = &scene.objects[inst.object_index];
            let p = inst.point_graspness.len() as u64;
            let stem = format!("{:03}", obj.model.id);
            let packed = packbits(&inst.collision_free, ad as usize);
            write_npy(&ld.join(format!("collision_free_{stem}.npy")), &[p, lc.num_views as u64, ad.div_ceil(8)], &packed)?;
            write_npy(&ld.join(format!("point_graspness_{stem}.npy")), &[p], &inst.point_graspness)?;
            write_npy(&ld.join(format!("vacuum_quality_{stem}.npy")), &[inst.vacuum_quality.len() as u64], &inst.vacuum_quality)?;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x00CA_3E4A);
        for view in 0..self.config.views_per_scene {
            let pose = self.config.placement.sample(&mut rng);
            for &cam in &self.config.cameras {
                let frame = render(&scene, cam, &pose, &self.config.noise, seed ^ ((view as u64) << 32) ^ cam as u64);
                let fl = compute_frame_labels(&scene, &sl, &get, &frame, lc);
                let cd = dir.join(cam.name());
                let (w, h) = (frame.intrinsics.width, frame.intrinsics.height);
                let stem = format!("{view:04}");
                write_png_u16(&cd.join("depth").join(format!("{stem}.png")), w, h, &frame.depth_mm)?;
                write_png_u8(&cd.join("label").join(format!("{stem}.png")), w, h, &frame.label)?;
                let cam_inv = pose.inverse();
                let meta = FrameMeta {
                    camera: cam,
                    intrinsics: frame.intrinsics,
                    factor_depth: FACTOR_DEPTH,
                    camera_pose: to_mat(&pose),
                    object_ids: scene.objects.iter().map(|o| o.model.id).collect(),
                    object_poses: scene.objects.iter().map(|o| to_mat(&(cam_inv * o.pose))).collect(),
                };
                write_json(&cd.join("meta").join(format!("{stem}.json")), &meta)?;
                let fd = cd.join("labels");
                let (hw, hh) = (u64::from(h), u64::from(w));
                write_npy(&fd.join(format!("{stem}_parallel_graspness.npy")), &[hw, hh], &fl.parallel_graspness)?;
                write_npy(&fd.join(format!("{stem}_vacuum_graspness.npy")), &[hw, hh], &fl.vacuum_graspness)?;
                write_npy(&fd.join(format!("{stem}_gripper.npy")), &[hw, hh], &fl.gripper)?;
                let vis: Vec<u32> = fl
                    .visible_points
                    .iter()
                    .flat_map(|&(li, pi)| [scene.objects[sl.instances[li as usize].object_index].model.id, pi])
                    .collect();
                let k = fl.visible_points.len() as u64;
                write_npy(&fd.join(format!("{stem}_visible_points.npy")), &[k, 2], &vis)?;
                write_npy(&fd.join(format!("{stem}_view_graspness.npy")), &[k, lc.num_views as u64], &fl.view_graspness)?;
                write_npy(
                    &fd.join(format!("{stem}_view_index_map.npy")),
                    &[sl.instances.len() as u64, lc.num_views as u64],
                    &fl.view_index_map,
                )?;
            }
        }
        let record = SceneRecord {
            format: FORMAT_VERSION,
            scene_id: id,
            split,
            seed,
            objects: scene
                .objects
                .iter()
                .map(|o| ObjectRecord { instance: o.instance, object_id: o.model.id, name: o.model.name.clone(), pose: to_mat(&o.pose) })
                .collect(),
            cameras: self.config.cameras.clone(),
            views: self.config.views_per_scene,
        };
        write_json_atomic(&marker, &record)?;
        Ok(true)
    }

    /// Generates `scenes` scenes of each split in `splits`, in parallel, skipping finished ones.
    pub fn generate(&self, splits: &[SceneSplit], scenes: u32) -> Result<GenerationReport> {
        let start = std::time::Instant::now();
        let jobs: Vec<(SceneSplit, u32)> = splits.iter().flat_map(|&s| (0..scenes).map(move |i| (s, i))).collect();
        let pb = bar(&self.progress, jobs.len() as u64, "scenes");
        let results = jobs
            .par_iter()
            .map(|&(s, i)| {
                let r = self.generate_scene(s, i);
                pb.inc(1);
                r
            })
            .collect::<Result<Vec<bool>>>()?;
        pb.finish();
        let generated = results.iter().filter(|&&g| g).count();
        Ok(GenerationReport {
            generated,
            skipped: results.len() - generated,
            object_labels_computed: 0,
            seconds: start.elapsed().as_secs_f64(),
        })
    }
}

/// One frame read back from disk.
#[derive(Clone, Debug)]
pub struct FrameData {
    pub meta: FrameMeta,
    pub depth_mm: Vec<u16>,
    pub label: Vec<u8>,
}

/// Frame labels read back from disk.
#[derive(Clone, Debug)]
pub struct FrameLabelData {
    pub parallel_graspness: Vec<f32>,
    pub vacuum_graspness: Vec<f32>,
    pub gripper: Vec<u8>,
    /// (object id, label point index) per visible point.
    pub visible_points: Vec<[u32; 2]>,
    pub view_graspness: Vec<f32>,
    pub view_index_map: Vec<u16>,
}

/// Per-point training targets of one frame: the valid pixels of the (noisy) depth image
/// back-projected into the camera frame, with their labels.
#[derive(Clone, Debug)]
pub struct TrainingFrame {
    pub meta: FrameMeta,
    /// Camera-frame points of the valid depth pixels, metres.
    pub points: Vec<Point3<f32>>,
    /// Row-major pixel index (v · width + u) of each point.
    pub pixels: Vec<u32>,
    /// Library object id of each point's object, −1 for the table / background.
    pub object_id: Vec<i32>,
    pub parallel_graspness: Vec<f32>,
    pub vacuum_graspness: Vec<f32>,
    /// 0 background, 1 parallel, 2 vacuum.
    pub gripper: Vec<u8>,
}

/// A dataset opened for reading.
pub struct Dataset {
    pub root: PathBuf,
    pub config: DatasetConfig,
    pub library: ObjectLibrary,
}

impl Dataset {
    pub fn open(root: &Path) -> Result<Self> {
        let config: DatasetConfig = read_json(&root.join("dataset.json"))?;
        let library = ObjectLibrary::new(config.library.clone())?;
        Ok(Dataset { root: root.to_path_buf(), config, library })
    }

    /// Finished scenes of a split, ascending.
    pub fn scene_ids(&self, split: SceneSplit) -> Result<Vec<u32>> {
        let dir = self.root.join("scenes");
        let mut ids = Vec::new();
        let entries = match std::fs::read_dir(&dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(ids),
            Err(e) => return Err(SimError::io(dir, e)),
        };
        for entry in entries {
            let entry = entry.map_err(|e| SimError::io(&dir, e))?;
            let name = entry.file_name();
            let Some(id) = name.to_str().and_then(|n| n.strip_prefix("scene_")).and_then(|n| n.parse::<u32>().ok()) else {
                continue;
            };
            if split_of(id) == Some(split) && entry.path().join("scene.json").exists() {
                ids.push(id);
            }
        }
        ids.sort_unstable();
        Ok(ids)
    }

    pub fn read_scene_record(&self, id: u32) -> Result<SceneRecord> {
        read_json(&scene_dir(&self.root, id).join("scene.json"))
    }

    /// The scene with its stored poses (bit-exact to the generated one up to f32 round trip).
    pub fn scene(&self, id: u32) -> Result<Scene> {
        let rec = self.read_scene_record(id)?;
        let objects = rec
            .objects
            .iter()
            .map(|o| Ok(SceneObject { instance: o.instance, model: self.library.get(o.object_id)?.clone(), pose: from_mat(&o.pose) }))
            .collect::<Result<Vec<_>>>()?;
        Ok(Scene { seed: rec.seed, objects, config: self.config.scene.clone() })
    }

    pub fn read_frame(&self, id: u32, camera: CameraKind, view: usize) -> Result<FrameData> {
        let cd = scene_dir(&self.root, id).join(camera.name());
        let stem = format!("{view:04}");
        let meta: FrameMeta = read_json(&cd.join("meta").join(format!("{stem}.json")))?;
        let (w, h, depth) = read_png_grey(&cd.join("depth").join(format!("{stem}.png")))?;
        let label_path = cd.join("label").join(format!("{stem}.png"));
        let (lw, lh, label) = read_png_grey(&label_path)?;
        if (w, h) != (meta.intrinsics.width, meta.intrinsics.height) || (lw, lh) != (w, h) {
            return Err(SimError::format(label_path, "image size disagrees with the intrinsics"));
        }
        Ok(FrameData { meta, depth_mm: depth, label: label.into_iter().map(|v| v.min(255) as u8).collect() })
    }

    pub fn read_frame_labels(&self, id: u32, camera: CameraKind, view: usize) -> Result<FrameLabelData> {
        let fd = scene_dir(&self.root, id).join(camera.name()).join("labels");
        let stem = format!("{view:04}");
        let f = |name: &str| fd.join(format!("{stem}_{name}.npy"));
        Ok(FrameLabelData {
            parallel_graspness: read_npy::<f32>(&f("parallel_graspness"))?.1,
            vacuum_graspness: read_npy::<f32>(&f("vacuum_graspness"))?.1,
            gripper: read_npy::<u8>(&f("gripper"))?.1,
            visible_points: read_npy::<u32>(&f("visible_points"))?.1.chunks_exact(2).map(|c| [c[0], c[1]]).collect(),
            view_graspness: read_npy::<f32>(&f("view_graspness"))?.1,
            view_index_map: read_npy::<u16>(&f("view_index_map"))?.1,
        })
    }

    /// The frame as a labelled point cloud (what the trainer samples its N points from).
    pub fn training_frame(&self, id: u32, camera: CameraKind, view: usize) -> Result<TrainingFrame> {
        let frame = self.read_frame(id, camera, view)?;
        let labels = self.read_frame_labels(id, camera, view)?;
        let n = frame.depth_mm.len();
        if labels.parallel_graspness.len() != n || labels.vacuum_graspness.len() != n || labels.gripper.len() != n {
            return Err(SimError::format(
                scene_dir(&self.root, id).join(camera.name()).join("labels"),
                "label maps disagree with the image size",
            ));
        }
        let k = frame.meta.intrinsics;
        let w = k.width as usize;
        let mut out = TrainingFrame {
            meta: frame.meta.clone(),
            points: Vec::new(),
            pixels: Vec::new(),
            object_id: Vec::new(),
            parallel_graspness: Vec::new(),
            vacuum_graspness: Vec::new(),
            gripper: Vec::new(),
        };
        for (i, &d) in frame.depth_mm.iter().enumerate() {
            if d == 0 {
                continue;
            }
            let z = f32::from(d) / frame.meta.factor_depth;
            let (u, v) = ((i % w) as f32, (i / w) as f32);
            out.points.push(Point3::new((u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z));
            out.pixels.push(i as u32);
            out.object_id.push(i32::from(frame.label[i]) - 1);
            out.parallel_graspness.push(labels.parallel_graspness[i]);
            out.vacuum_graspness.push(labels.vacuum_graspness[i]);
            out.gripper.push(labels.gripper[i]);
        }
        Ok(out)
    }

    /// Object-level labels from `models/`.
    pub fn object_labels(&self, object_id: u32) -> Result<ObjectLabels> {
        let model = self.library.get(object_id)?;
        read_object_labels(&object_dir(&self.root, model), object_id)
    }

    /// Scene-level vacuum quality (seal × wrench, 0 in collision) of one object's vacuum points.
    pub fn vacuum_quality(&self, id: u32, object_id: u32) -> Result<Vec<f32>> {
        let path = scene_dir(&self.root, id).join("labels").join(format!("vacuum_quality_{object_id:03}.npy"));
        Ok(read_npy::<f32>(&path)?.1)
    }

    /// Scene-level collision mask of one object (per label grasp).
    pub fn collision_free(&self, id: u32, object_id: u32) -> Result<Vec<bool>> {
        let path = scene_dir(&self.root, id).join("labels").join(format!("collision_free_{object_id:03}.npy"));
        let (_, bytes) = read_npy::<u8>(&path)?;
        let lc = &self.config.labels;
        Ok(unpackbits(&bytes, lc.num_angles * lc.depths.len()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dataset_round_trip_and_resume() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = DatasetConfig::preview();
        let (writer, computed) = DatasetWriter::create(dir.path(), cfg.clone(), false).unwrap();
        assert_eq!(computed, writer.library().objects.len());
        let report = writer.generate(&[SceneSplit::Train], 1).unwrap();
        assert_eq!((report.generated, report.skipped), (1, 0));
        // Resuming skips the finished scene and reuses the object labels.
        let (writer2, computed2) = DatasetWriter::create(dir.path(), cfg.clone(), false).unwrap();
        assert_eq!(computed2, 0);
        assert_eq!(writer2.generate(&[SceneSplit::Train], 1).unwrap().skipped, 1);
        // Another configuration is refused.
        let other = DatasetConfig { seed: 9, ..cfg.clone() };
        assert!(DatasetWriter::create(dir.path(), other, false).is_err());

        let ds = Dataset::open(dir.path()).unwrap();
        let ids = ds.scene_ids(SceneSplit::Train).unwrap();
        assert_eq!(ids, vec![0]);
        let scene = ds.scene(0).unwrap();
        let regenerated = Scene::generate(&ds.library, SceneSplit::Train, &cfg.scene, ds.read_scene_record(0).unwrap().seed).unwrap();
        assert_eq!(scene.objects.len(), regenerated.objects.len());
        for (a, b) in scene.objects.iter().zip(&regenerated.objects) {
            assert_eq!(a.model.id, b.model.id);
            assert!((a.pose.translation.vector - b.pose.translation.vector).norm() < 1e-6);
            assert!(a.pose.rotation.angle_to(&b.pose.rotation) < 1e-4);
        }
        let cam = cfg.cameras[0];
        let frame = ds.read_frame(0, cam, 0).unwrap();
        let pose = from_mat(&frame.meta.camera_pose);
        let rendered = render(&regenerated, cam, &pose, &cfg.noise, ds.read_scene_record(0).unwrap().seed ^ cam as u64);
        assert_eq!(frame.label, rendered.label);
        let same = frame.depth_mm.iter().zip(&rendered.depth_mm).filter(|(a, b)| a == b).count();
        assert!(same as f32 > 0.99 * frame.depth_mm.len() as f32, "{same}");
        let labels = ds.read_frame_labels(0, cam, 0).unwrap();
        let tf = ds.training_frame(0, cam, 0).unwrap();
        assert_eq!(tf.points.len(), frame.depth_mm.iter().filter(|&&d| d > 0).count());
        // Camera-frame points land on the table (z ≈ 0 in the world) or on objects above it.
        for (p, &o) in tf.points.iter().zip(&tf.object_id).step_by(97) {
            let zw = (pose * p).z;
            if o < 0 { assert!(zw.abs() < 0.01, "table point at {zw}") } else { assert!(zw > -0.01) }
        }
        assert_eq!(labels.parallel_graspness.len(), frame.depth_mm.len());
        assert_eq!(labels.view_graspness.len(), labels.visible_points.len() * cfg.labels.num_views);
        let ol = ds.object_labels(scene.objects[0].model.id).unwrap();
        let cf = ds.collision_free(0, scene.objects[0].model.id).unwrap();
        assert_eq!(cf.len(), ol.scores.len());
        assert_eq!(packbits(&unpackbits(&[0b1010_0000, 0xff], 12), 12), vec![0b1010_0000, 0xf0]);
    }
}
