//! A reader for the real GraspNet-1Billion layout, so a user with that dataset trains the
//! same network, refiner included:
//!
//! ```text
//! <root>/scenes/scene_XXXX/<camera>/depth/VVVV.png     uint16 depth, `factor_depth` units/m
//! <root>/scenes/scene_XXXX/<camera>/label/VVVV.png     uint8 object index + 1, 0 background
//! <root>/scenes/scene_XXXX/<camera>/meta/VVVV.mat      MATLAB v5: intrinsic_matrix, factor_depth,
//!                                                      cls_indexes [1, K], poses [3, 4, K]
//! <root>/scenes/scene_XXXX/<camera>/camera_poses.npy   [256, 4, 4] and cam0_wrt_table.npy [4, 4]
//!                                                      (optional: the workspace box)
//! <root>/graspness/scene_XXXX/<camera>/VVVV.npy        float [N] or [N, 1] point graspness (optional)
//! <root>/grasp_label/OOO_labels.npz                    points [P, 3], scores [P, V, A, D] (μ),
//!                                                      offsets [P, V, A, D, 3] (angle, depth, width)
//!                                                      or width [P, V, A, D] (GSNet's simplified
//!                                                      labels; also read from grasp_label_simplified/),
//!                                                      collision [P, V, A, D] bool (optional: with
//!                                                      the object itself)
//! <root>/collision_label/scene_XXXX/collision_labels.npz   arr_k [P, V, A, D] bool, k-th object of
//!                                                      cls_indexes, true where the grasp collides
//! ```
//!
//! With the camera poses, a frame keeps only the points inside the objects' box in the table
//! frame grown by 2 cm (GSNet's workspace mask); without them, every valid-depth pixel. The
//! graspness file (GSNet's `generate_graspness.py`) holds one value per valid-depth pixel in
//! row-major order, or one per pixel inside the workspace box (its `remove_outlier`). It is
//! optional: without it each object point takes the graspness of its object's nearest label
//! point (the fraction of that point's grasps force-closed at μ ≤ 0.8 and free of collision,
//! GSNet's rule and the simulated dataset's), min-max normalised over the frame's object
//! points. GraspNet's object `OOO` is `cls_index − 1`
//! (the label image's value − 1). The labels' views, angles and depths are GSNet's, the
//! project's own: template views on the Fibonacci sphere, 12 in-plane angles over π,
//! depths 0.01–0.04 m; a grasp's friction coefficient is rounded up to the next of the
//! project's μ levels (0.2, 0.4, …, 1.2: a grasp force-closed at μ = 0.3 is one at 0.4), and
//! grasps wider than the model's `max_width_m` are dropped, as GSNet's label mask does.
//! GraspNet has no vacuum labels, so runs on this layout use `task = "parallel"`.

use std::collections::HashMap;
use std::num::NonZeroUsize;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use lru::LruCache;
use multigrasp_geometry::Point;
use multigrasp_geometry::grasp::fibonacci_views;
use multigrasp_geometry::neighbors::KdTree;
use multigrasp_sim::io::read_png_grey;
use multigrasp_sim::labels::{GRIPPER_BACKGROUND, GRIPPER_PARALLEL, ObjectLabels};
use nalgebra::{Isometry3, Matrix4, Vector3};
use rand::Rng;

use crate::config::{AugmentConfig, SeedConfig};
use crate::data::{BitMask, FrameInstance, RefinerShape, TrainSample, augmentation, level_at_most, mat_to_iso, pick_points, seed_targets};
use crate::error::{Result, TrainError};

/// Pinhole intrinsics, depth scale and object poses of a frame's `meta/VVVV.mat`.
#[derive(Clone, Debug, PartialEq)]
pub struct GraspNetMeta {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    /// Depth PNG units per metre.
    pub factor_depth: f32,
    /// The scene's objects in `cls_indexes` order (the collision labels' order).
    pub objects: Vec<GraspNetObject>,
}

/// An object of a frame: GraspNet's 0-based object index and its pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GraspNetObject {
    /// `cls_index − 1`: the `OOO` of `grasp_label/OOO_labels.npz`, the label image's value − 1.
    pub object: u32,
    /// Object → camera.
    pub pose: Isometry3<f32>,
}

/// One frame as a labelled cloud.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GraspNetFrame {
    /// Camera-frame points of the valid-depth pixels, metres; only those inside the workspace
    /// box (GSNet's `get_workspace_mask`) when the scene has its camera poses.
    pub points: Vec<[f32; 3]>,
    /// GraspNet object index (label − 1) per point, −1 for background.
    pub object: Vec<i32>,
    /// GSNet's point graspness from `graspness/`, when that file exists.
    pub graspness: Option<Vec<f32>>,
    /// The frame's objects, in the meta file's order.
    pub objects: Vec<GraspNetObject>,
}

fn numeric(path: &Path, mat: &matfile::MatFile, name: &str) -> Result<Vec<f64>> {
    let array = mat.find_by_name(name).ok_or_else(|| TrainError::format(path, format!("no variable `{name}`")))?;
    fn wide<T: Copy>(v: &[T], f: impl Fn(T) -> f64) -> Vec<f64> {
        v.iter().map(|&x| f(x)).collect()
    }
    use matfile::NumericData as N;
    // Integer classes (GraspNet stores `cls_indexes` as integers) widen exactly, except
    // 64-bit values beyond 2^53, which no index or intrinsic reaches.
    Ok(match array.data() {
        N::Double { real, .. } => real.clone(),
        N::Single { real, .. } => wide(real, f64::from),
        N::Int8 { real, .. } => wide(real, f64::from),
        N::UInt8 { real, .. } => wide(real, f64::from),
        N::Int16 { real, .. } => wide(real, f64::from),
        N::UInt16 { real, .. } => wide(real, f64::from),
        N::Int32 { real, .. } => wide(real, f64::from),
        N::UInt32 { real, .. } => wide(real, f64::from),
        N::Int64 { real, .. } => wide(real, |x| x as f64),
        N::UInt64 { real, .. } => wide(real, |x| x as f64),
    })
}

/// Reads `intrinsic_matrix` (3×3, column-major in the file), `factor_depth`, and the objects'
/// `cls_indexes` with their `poses` (3×4×K, column-major).
pub fn read_meta(path: &Path) -> Result<GraspNetMeta> {
    let file = std::fs::File::open(path).map_err(|e| TrainError::io(path, e))?;
    let mat = matfile::MatFile::parse(std::io::BufReader::new(file))
        .map_err(|e| TrainError::format(path, format!("not a MATLAB v5 file: {e:?}")))?;
    let k = numeric(path, &mat, "intrinsic_matrix")?;
    if k.len() != 9 {
        return Err(TrainError::format(path, "`intrinsic_matrix` is not 3×3"));
    }
    let f = numeric(path, &mat, "factor_depth")?;
    let factor = *f.first().ok_or_else(|| TrainError::format(path, "`factor_depth` is empty"))?;
    // Column-major: K[r][c] = k[c * 3 + r].
    let meta = GraspNetMeta {
        fx: k[0] as f32,
        fy: k[4] as f32,
        cx: k[6] as f32,
        cy: k[7] as f32,
        factor_depth: factor as f32,
        objects: Vec::new(),
    };
    if !(meta.fx > 0.0 && meta.fy > 0.0 && meta.factor_depth > 0.0)
        || [meta.fx, meta.fy, meta.cx, meta.cy, meta.factor_depth].iter().any(|v| !v.is_finite())
    {
        return Err(TrainError::format(path, format!("degenerate intrinsics {meta:?}")));
    }
    let classes = numeric(path, &mat, "cls_indexes")?;
    let poses = numeric(path, &mat, "poses")?;
    if poses.len() != 12 * classes.len() {
        return Err(TrainError::format(
            path,
            format!("`poses` holds {} values for {} objects (expected 3×4 each)", poses.len(), classes.len()),
        ));
    }
    let objects = classes
        .iter()
        .enumerate()
        .map(|(k, &c)| {
            if !(c >= 1.0 && c.fract() == 0.0 && c <= f64::from(u32::MAX)) {
                return Err(TrainError::format(path, format!("`cls_indexes` entry {k} is {c}, not an index ≥ 1")));
            }
            // Column-major 3×4×K: P[r][c] of object k at r + 3c + 12k.
            let p = &poses[12 * k..12 * (k + 1)];
            let mut m = [[0.0f32; 4]; 4];
            for (r, row) in m.iter_mut().enumerate().take(3) {
                for (col, v) in row.iter_mut().enumerate() {
                    *v = p[r + 3 * col] as f32;
                }
            }
            m[3][3] = 1.0;
            if m.iter().flatten().any(|v| !v.is_finite()) {
                return Err(TrainError::format(path, format!("pose {k} is not finite")));
            }
            Ok(GraspNetObject { object: c as u32 - 1, pose: mat_to_iso(&m) })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(GraspNetMeta { objects, ..meta })
}

/// A `.npz` archive (numpy's zip of `.npy` members), read member by member.
pub struct NpzArchive {
    path: PathBuf,
    zip: zip::ZipArchive<std::io::BufReader<std::fs::File>>,
}

/// A numeric array of an archive with its shape.
type Array<T> = (Vec<u64>, Vec<T>);

impl NpzArchive {
    pub fn open(path: &Path) -> Result<Self> {
        let file = std::fs::File::open(path).map_err(|e| TrainError::io(path, e))?;
        let zip = zip::ZipArchive::new(std::io::BufReader::new(file))
            .map_err(|e| TrainError::format(path, format!("not an .npz archive: {e}")))?;
        Ok(Self { path: path.to_path_buf(), zip })
    }

    pub fn contains(&self, name: &str) -> bool {
        let member = format!("{name}.npy");
        self.zip.file_names().any(|n| n == member)
    }

    fn member(&mut self, name: &str) -> Result<npyz::NpyFile<std::io::BufReader<zip::read::ZipFile<'_>>>> {
        let path = &self.path;
        let member = self.zip.by_name(&format!("{name}.npy")).map_err(|e| TrainError::format(path, format!("array `{name}`: {e}")))?;
        npyz::NpyFile::new(std::io::BufReader::new(member)).map_err(|e| TrainError::io(path, e))
    }

    /// Array `name` as `T` (its dtype must be `T`'s).
    pub fn read<T: npyz::Deserialize>(&mut self, name: &str) -> Result<Array<T>> {
        let path = self.path.clone();
        read_elements(self.member(name)?, &path, name, 1, 0, |v: T| v)
    }

    /// A float array (float32 or float64 in the file) as f32.
    pub fn read_f32(&mut self, name: &str) -> Result<Array<f32>> {
        self.read_f32_strided(name, 1, 0)
    }

    /// Elements `i % stride == phase` of a float array as f32, streamed out of the archive
    /// (a raw label file's `offsets` is ≈ 0.6 GB unpacked; only its widths are kept).
    pub fn read_f32_strided(&mut self, name: &str, stride: usize, phase: usize) -> Result<Array<f32>> {
        let path = self.path.clone();
        read_floats(self.member(name)?, &path, name, stride, phase)
    }
}

/// A float `.npy` file (float32 or float64) as f32.
pub fn read_npy_f32(path: &Path) -> Result<Array<f32>> {
    let file = std::fs::File::open(path).map_err(|e| TrainError::io(path, e))?;
    let npy = npyz::NpyFile::new(std::io::BufReader::new(file)).map_err(|e| TrainError::io(path, e))?;
    read_floats(npy, path, "array", 1, 0)
}

fn read_floats<R: std::io::Read>(npy: npyz::NpyFile<R>, path: &Path, name: &str, stride: usize, phase: usize) -> Result<Array<f32>> {
    let wide = matches!(npy.dtype(), npyz::DType::Plain(t)
        if t.type_char() == npyz::TypeChar::Float && t.num_bytes() == Some(8));
    if wide {
        read_elements(npy, path, name, stride, phase, |v: f64| v as f32)
    } else {
        read_elements(npy, path, name, stride, phase, |v: f32| v)
    }
}

/// Elements `i` of an array with `i % stride == phase`, streamed, in C order.
fn read_elements<R: std::io::Read, T: npyz::Deserialize, U>(
    npy: npyz::NpyFile<R>,
    path: &Path,
    name: &str,
    stride: usize,
    phase: usize,
    convert: impl Fn(T) -> U,
) -> Result<Array<U>> {
    if npy.order() != npyz::Order::C && npy.shape().len() > 1 {
        return Err(TrainError::format(path, format!("`{name}` is in Fortran order")));
    }
    let shape = npy.shape().to_vec();
    let bad = |e: &dyn std::fmt::Display| TrainError::format(path, format!("`{name}`: {e}"));
    let mut out = Vec::with_capacity(usize::try_from(npy.len()).unwrap_or(0) / stride.max(1));
    for (i, v) in npy.data::<T>().map_err(|e| bad(&e))?.enumerate() {
        let v = v.map_err(|e| bad(&e))?;
        if i % stride == phase {
            out.push(convert(v));
        }
    }
    Ok((shape, out))
}

fn expect_shape(path: &Path, name: &str, shape: &[u64], want: &[u64]) -> Result<()> {
    if shape != want {
        return Err(TrainError::format(path, format!("`{name}` has shape {shape:?}, expected {want:?}")));
    }
    Ok(())
}

/// The project's μ level (`multigrasp_sim::labels::mu_level`, 0 for no grasp) of a GraspNet
/// friction coefficient, where ≤ 0 is GraspNet's "no grasp".
pub fn mu_level(friction: f32) -> u8 {
    if friction <= 0.0 {
        return 0;
    }
    multigrasp_sim::labels::mu_level(friction)
}

/// Reads the grasp labels of GraspNet object `object` (`grasp_label/OOO_labels.npz`, or GSNet's
/// `grasp_label_simplified/`) in the project's layout; grasps that collide with the object
/// or are wider than `max_width_m` are dropped.
pub fn read_object_labels(root: &Path, object: u32, max_width_m: f32) -> Result<ObjectLabels> {
    let name = format!("{object:03}_labels.npz");
    let full = root.join("grasp_label").join(&name);
    let simplified = root.join("grasp_label_simplified").join(&name);
    let path = if !full.exists() && simplified.exists() { simplified } else { full };
    let mut npz = NpzArchive::open(&path)?;
    let (pshape, flat) = npz.read_f32("points")?;
    if pshape.len() != 2 || pshape[1] != 3 {
        return Err(TrainError::format(&path, format!("`points` has shape {pshape:?}, expected [P, 3]")));
    }
    let (sshape, friction) = npz.read_f32("scores")?;
    let [p, v, a, d] = sshape[..] else {
        return Err(TrainError::format(&path, format!("`scores` has shape {sshape:?}, expected [P, views, angles, depths]")));
    };
    expect_shape(&path, "scores", &sshape, &[pshape[0], v, a, d])?;
    let widths: Vec<f32> = if npz.contains("width") {
        let (wshape, w) = npz.read_f32("width")?;
        expect_shape(&path, "width", &wshape, &sshape)?;
        w
    } else {
        // (angle, depth, width) per grasp: keep the widths.
        let (oshape, widths) = npz.read_f32_strided("offsets", 3, 2)?;
        expect_shape(&path, "offsets", &oshape, &[p, v, a, d, 3])?;
        widths
    };
    // The raw labels flag grasps that collide with the object itself; GSNet's simplified
    // ones leave them out.
    let self_collision = if npz.contains("collision") {
        let (cshape, c) = npz.read::<bool>("collision")?;
        expect_shape(&path, "collision", &cshape, &sshape)?;
        c
    } else {
        vec![false; friction.len()]
    };
    let (scores, widths): (Vec<u8>, Vec<f32>) = friction
        .iter()
        .zip(&widths)
        .zip(&self_collision)
        .map(|((&mu, &w), &collides)| match mu_level(mu) {
            level if level > 0 && !collides && w > 0.0 && w <= max_width_m => (level, w),
            _ => (0, 0.0),
        })
        .unzip();
    Ok(ObjectLabels {
        object_id: object,
        num_views: v as usize,
        num_angles: a as usize,
        num_depths: d as usize,
        points: flat.chunks_exact(3).map(|c| nalgebra::Point3::new(c[0], c[1], c[2])).collect(),
        scores,
        widths,
        vacuum_points: Vec::new(),
        vacuum_normals: Vec::new(),
        seal: Vec::new(),
    })
}

/// Reads a scene's collision labels: per object of `cls_indexes` (in that order), a flag per
/// grasp, true where the grasp is free of collision with the scene, with the array's shape.
pub fn read_collision_labels(root: &Path, scene: u32) -> Result<Vec<Array<bool>>> {
    let path = root.join("collision_label").join(format!("scene_{scene:04}")).join("collision_labels.npz");
    let mut npz = NpzArchive::open(&path)?;
    let mut out = Vec::new();
    while npz.contains(&format!("arr_{}", out.len())) {
        let (shape, collides) = npz.read::<bool>(&format!("arr_{}", out.len()))?;
        out.push((shape, collides.into_iter().map(|c| !c).collect()));
    }
    Ok(out)
}

/// A GraspNet-1Billion root and camera (`realsense` or `kinect`).
#[derive(Clone, Debug)]
pub struct GraspNetLayout {
    pub root: PathBuf,
    pub camera: String,
}

impl GraspNetLayout {
    fn scene(&self, scene: u32) -> PathBuf {
        self.root.join("scenes").join(format!("scene_{scene:04}")).join(&self.camera)
    }

    /// Reads frame `view` of `scene`.
    pub fn read_frame(&self, scene: u32, view: u32) -> Result<GraspNetFrame> {
        let dir = self.scene(scene);
        let stem = format!("{view:04}");
        let depth_path = dir.join("depth").join(format!("{stem}.png"));
        let label_path = dir.join("label").join(format!("{stem}.png"));
        let meta = read_meta(&dir.join("meta").join(format!("{stem}.mat")))?;
        let (w, h, depth) = read_png_grey(&depth_path)?;
        let (lw, lh, label) = read_png_grey(&label_path)?;
        if (lw, lh) != (w, h) {
            return Err(TrainError::format(&label_path, format!("{lw}×{lh}, the depth image is {w}×{h}")));
        }
        let g_path = self.root.join("graspness").join(format!("scene_{scene:04}")).join(&self.camera).join(format!("{stem}.npy"));
        let graspness = if g_path.exists() { Some(read_npy_f32(&g_path)?.1) } else { None };
        let mut out = GraspNetFrame::default();
        for (i, &d) in depth.iter().enumerate() {
            if d == 0 {
                continue;
            }
            let z = f32::from(d) / meta.factor_depth;
            let (u, v) = ((i % w as usize) as f32, (i / w as usize) as f32);
            out.points.push([(u - meta.cx) * z / meta.fx, (v - meta.cy) * z / meta.fy, z]);
            out.object.push(i32::from(label[i]) - 1);
        }
        let keep = match self.camera_to_table(scene, view)? {
            Some(t) => workspace_mask(&out.points, &out.object, &t),
            None => vec![true; out.points.len()],
        };
        let kept = keep.iter().filter(|&&k| k).count();
        // GSNet writes one value per point it trains on: every valid-depth pixel, or only
        // those in the workspace box (`remove_outlier`).
        out.graspness = match graspness {
            Some(g) if g.len() == out.points.len() => Some(select(&g, &keep)),
            Some(g) if g.len() == kept => Some(g),
            Some(g) => {
                return Err(TrainError::format(
                    &g_path,
                    format!(
                        "{} values: expected one per valid-depth pixel ({}) or per pixel inside \
                         the workspace box ({kept})",
                        g.len(),
                        out.points.len()
                    ),
                ));
            }
            None => None,
        };
        out.points = select(&out.points, &keep);
        out.object = select(&out.object, &keep);
        out.objects = meta.objects;
        Ok(out)
    }

    /// Camera → table transform of `view` (`cam0_wrt_table.npy` · `camera_poses.npy[view]`),
    /// when the scene has both files.
    pub fn camera_to_table(&self, scene: u32, view: u32) -> Result<Option<Matrix4<f32>>> {
        let dir = self.scene(scene);
        let (poses_path, align_path) = (dir.join("camera_poses.npy"), dir.join("cam0_wrt_table.npy"));
        if !poses_path.exists() || !align_path.exists() {
            return Ok(None);
        }
        let (ashape, align) = read_npy_f32(&align_path)?;
        expect_shape(&align_path, "cam0_wrt_table", &ashape, &[4, 4])?;
        let (pshape, poses) = read_npy_f32(&poses_path)?;
        let v = u64::from(view);
        if pshape.len() != 3 || pshape[1..] != [4, 4] || v >= pshape[0] {
            return Err(TrainError::format(&poses_path, format!("shape {pshape:?} has no 4×4 pose for view {view}")));
        }
        let at = 16 * view as usize;
        Ok(Some(Matrix4::from_row_slice(&align) * Matrix4::from_row_slice(&poses[at..at + 16])))
    }
}

/// Margin around the objects' box in the table frame, m (GSNet's `get_workspace_mask`,
/// `outlier = 0.02`).
pub const WORKSPACE_MARGIN_M: f32 = 0.02;

/// Points inside the axis-aligned box of the object points in the table frame, grown by
/// [`WORKSPACE_MARGIN_M`] (strict bounds, as GSNet's); all of them when no point is on an object.
fn workspace_mask(points: &[[f32; 3]], object: &[i32], camera_to_table: &Matrix4<f32>) -> Vec<bool> {
    let table: Vec<nalgebra::Point3<f32>> = points.iter().map(|p| camera_to_table.transform_point(&nalgebra::Point3::from(*p))).collect();
    let (mut lo, mut hi) = (Vector3::repeat(f32::MAX), Vector3::repeat(f32::MIN));
    for (p, _) in table.iter().zip(object).filter(|(_, o)| **o >= 0) {
        lo = lo.inf(&p.coords);
        hi = hi.sup(&p.coords);
    }
    if lo.x > hi.x {
        return vec![true; points.len()];
    }
    let (lo, hi) = (lo.add_scalar(-WORKSPACE_MARGIN_M), hi.add_scalar(WORKSPACE_MARGIN_M));
    table.iter().map(|p| (0..3).all(|a| p[a] > lo[a] && p[a] < hi[a])).collect()
}

fn select<T: Copy>(values: &[T], keep: &[bool]) -> Vec<T> {
    values.iter().zip(keep).filter(|(_, k)| **k).map(|(v, _)| *v).collect()
}

/// Scenes whose collision labels stay decoded (≈ 1.8 kB per label point of each object).
const COLLISION_CACHE_SCENES: usize = 16;

/// A label grasp counts towards point graspness when force-closed at this friction
/// (GSNet's `generate_graspness.py`, and the simulated dataset's `graspness_mu`).
pub const POINT_GRASPNESS_MU: f32 = 0.8;

/// A scene's collision labels, per object of `cls_indexes`, and the point graspness they
/// give (computed on first use: only frames without a graspness file need it).
struct SceneLabels {
    collision_free: Vec<Arc<BitMask>>,
    point_graspness: OnceLock<Vec<Vec<f32>>>,
}

/// Per label point: the fraction of its grasps that are good (μ ≤ [`POINT_GRASPNESS_MU`])
/// and collision-free.
pub(crate) fn point_graspness(labels: &ObjectLabels, collision_free: &BitMask) -> Vec<f32> {
    let per_point = labels.num_views * labels.num_angles * labels.num_depths;
    let good = level_at_most(POINT_GRASPNESS_MU);
    (0..labels.points.len())
        .map(|p| {
            let range = p * per_point..(p + 1) * per_point;
            let n = range
                .filter(|&i| {
                    let s = labels.scores[i];
                    s > 0 && s <= good && collision_free.get(i)
                })
                .count();
            n as f32 / per_point.max(1) as f32
        })
        .collect()
}

/// The frames of a GraspNet-1Billion run with every target of SPEC §4's parallel task: the
/// per-point heads from the graspness files (or from the labels where there are none), the refiner's per-seed targets from the object
/// grasp labels and the scene collision labels (GSNet's `process_grasp_labels`, the same
/// code path as the simulated dataset's). Object labels are kept once read (≈ 72 kB per
/// label point); collision labels for the last [`COLLISION_CACHE_SCENES`] scenes.
pub struct GraspNetTrainingSet {
    layout: GraspNetLayout,
    frames: Vec<(u32, u32)>,
    shape: RefinerShape,
    max_width_m: f32,
    templates: Arc<Vec<Vector3<f32>>>,
    labels: Mutex<HashMap<u32, Arc<ObjectLabels>>>,
    scenes: Mutex<LruCache<u32, Arc<SceneLabels>>>,
}

impl GraspNetTrainingSet {
    /// `frames` are (scene, view) pairs; `shape` and `max_width_m` are the model's parallel
    /// refiner's, which every label file must match.
    pub fn new(layout: GraspNetLayout, frames: Vec<(u32, u32)>, shape: RefinerShape, max_width_m: f32) -> Result<Self> {
        if frames.is_empty() {
            return Err(TrainError::NoData(format!("no GraspNet frames selected under {}", layout.root.display())));
        }
        let cache = NonZeroUsize::new(COLLISION_CACHE_SCENES).unwrap_or(NonZeroUsize::MIN);
        Ok(Self {
            templates: Arc::new(fibonacci_views(shape.num_views)),
            layout,
            frames,
            shape,
            max_width_m,
            labels: Mutex::new(HashMap::new()),
            scenes: Mutex::new(LruCache::new(cache)),
        })
    }

    pub fn frames(&self) -> &[(u32, u32)] {
        &self.frames
    }

    fn labels_of(&self, object: u32) -> Result<Arc<ObjectLabels>> {
        let poisoned = || TrainError::NoData("label cache poisoned".into());
        if let Some(l) = self.labels.lock().map_err(|_| poisoned())?.get(&object) {
            return Ok(l.clone());
        }
        let l = read_object_labels(&self.layout.root, object, self.max_width_m)?;
        let s = self.shape;
        if (l.num_views, l.num_angles, l.num_depths) != (s.num_views, s.num_angles, s.num_depths) {
            return Err(TrainError::format(
                &self.layout.root.join("grasp_label").join(format!("{object:03}_labels.npz")),
                format!(
                    "labels of {} views × {} angles × {} depths; the model has {} × {} × {}",
                    l.num_views, l.num_angles, l.num_depths, s.num_views, s.num_angles, s.num_depths
                ),
            ));
        }
        let l = Arc::new(l);
        self.labels.lock().map_err(|_| poisoned())?.insert(object, l.clone());
        Ok(l)
    }

    fn scene_labels(&self, scene: u32, objects: &[GraspNetObject]) -> Result<Arc<SceneLabels>> {
        let poisoned = || TrainError::NoData("collision cache poisoned".into());
        if let Some(c) = self.scenes.lock().map_err(|_| poisoned())?.get(&scene) {
            return Ok(c.clone());
        }
        let path = self.layout.root.join("collision_label").join(format!("scene_{scene:04}")).join("collision_labels.npz");
        let arrays = read_collision_labels(&self.layout.root, scene)?;
        if arrays.len() != objects.len() {
            return Err(TrainError::format(&path, format!("{} arrays for the meta file's {} objects", arrays.len(), objects.len())));
        }
        let mut collision_free = Vec::with_capacity(arrays.len());
        for (o, (_, free)) in objects.iter().zip(&arrays) {
            let grasps = self.labels_of(o.object)?.scores.len();
            if free.len() != grasps {
                return Err(TrainError::format(
                    &path,
                    format!("object {:03}: {} collision flags for its {grasps} label grasps", o.object, free.len()),
                ));
            }
            collision_free.push(Arc::new(BitMask::from_bools(free)));
        }
        let c = Arc::new(SceneLabels { collision_free, point_graspness: OnceLock::new() });
        self.scenes.lock().map_err(|_| poisoned())?.put(scene, c.clone());
        Ok(c)
    }

    /// The frame's objects with their labels and collision masks.
    fn instances(&self, scene: &SceneLabels, objects: &[GraspNetObject]) -> Result<Vec<FrameInstance>> {
        objects
            .iter()
            .zip(&scene.collision_free)
            .map(|(o, free)| {
                Ok(FrameInstance { object_id: o.object, pose: o.pose, labels: self.labels_of(o.object)?, collision_free: free.clone() })
            })
            .collect()
    }

    /// Point graspness of every point of `frame` from the labels: its object's nearest label
    /// point's, min-max normalised over the object points; 0 on the background.
    fn graspness_from_labels(&self, frame: &GraspNetFrame, scene: &SceneLabels, instances: &[FrameInstance]) -> Result<Vec<f32>> {
        let per_point = match scene.point_graspness.get() {
            Some(g) => g,
            None => {
                let g = instances.iter().map(|inst| point_graspness(&inst.labels, &inst.collision_free)).collect();
                scene.point_graspness.get_or_init(|| g)
            }
        };
        let mut out = vec![0.0f32; frame.points.len()];
        for (k, inst) in instances.iter().enumerate() {
            let pts: Vec<Point> = inst.labels.points.iter().map(|p| [p.x, p.y, p.z]).collect();
            if pts.is_empty() {
                continue;
            }
            let tree = KdTree::new(&pts)?;
            for (i, p) in frame.points.iter().enumerate() {
                if frame.object[i] != inst.object_id as i32 {
                    continue;
                }
                let q = inst.pose.inverse_transform_point(&nalgebra::Point3::from(*p));
                if let Some(n) = tree.knn(&[q.x, q.y, q.z], 1)?.first() {
                    out[i] = per_point[k][n.index as usize];
                }
            }
        }
        let on_object: Vec<bool> = frame.object.iter().map(|&o| o >= 0).collect();
        let (lo, hi) = out.iter().zip(&on_object).filter(|(_, m)| **m).fold((f32::MAX, f32::MIN), |(l, h), (&v, _)| (l.min(v), h.max(v)));
        if lo <= hi {
            let span = (hi - lo).max(1e-8);
            for (v, &m) in out.iter_mut().zip(&on_object) {
                *v = if m { (*v - lo) / span } else { 0.0 };
            }
        }
        Ok(out)
    }

    /// Samples `num_points` points of frame `index`, augments them and builds every target
    /// of the parallel task.
    pub fn sample(
        &self,
        index: usize,
        num_points: usize,
        augment: &AugmentConfig,
        seeds: &SeedConfig,
        rng: &mut impl Rng,
    ) -> Result<TrainSample> {
        let &(scene, view) = self.frames.get(index).ok_or_else(|| TrainError::NoData(format!("frame {index} out of range")))?;
        let frame = self.layout.read_frame(scene, view)?;
        let n = frame.points.len();
        if n == 0 {
            return Err(TrainError::NoData(format!("scene {scene} view {view} has no valid depth")));
        }
        let scene_labels = self.scene_labels(scene, &frame.objects)?;
        let instances = self.instances(&scene_labels, &frame.objects)?;
        let graspness = match &frame.graspness {
            Some(g) => g.clone(),
            None => self.graspness_from_labels(&frame, &scene_labels, &instances)?,
        };
        let picked = pick_points(n, num_points, rng);
        let aug = augmentation(augment, rng);
        let mut s = TrainSample::default();
        for &i in &picked {
            let p = aug * Vector3::from(frame.points[i]);
            let object = frame.object[i] >= 0;
            s.points.push([p.x, p.y, p.z]);
            s.objectness.push(u8::from(object));
            s.parallel_graspness.push(graspness[i]);
            s.vacuum_graspness.push(0.0);
            s.gripper.push(if object { GRIPPER_PARALLEL } else { GRIPPER_BACKGROUND });
        }
        let object_of: Vec<i32> = picked.iter().map(|&i| frame.object[i]).collect();
        s.seeds = seed_targets(&s, &object_of, &instances, &aug, &self.templates, self.shape, seeds)?;
        Ok(s)
    }
}
