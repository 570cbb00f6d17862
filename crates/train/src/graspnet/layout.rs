//! The dataset's directory layout: a frame's meta file, depth and label images and graspness
//! file under `scenes/` and `graspness/`, and the camera poses that bound the workspace box.

use std::path::{Path, PathBuf};

use multigrasp_sim::io::read_png_grey;
use nalgebra::{Isometry3, Matrix4, Vector3};

use super::format::{expect_shape, numeric, read_npy_f32};
use crate::data::mat_to_iso;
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
