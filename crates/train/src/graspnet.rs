//! A reader for the real GraspNet-1Billion layout, so a user with that dataset trains the
//! same network:
//!
//! ```text
//! <root>/scenes/scene_XXXX/<camera>/depth/VVVV.png     uint16 depth, `factor_depth` units/m
//! <root>/scenes/scene_XXXX/<camera>/label/VVVV.png     uint8 object index + 1, 0 background
//! <root>/scenes/scene_XXXX/<camera>/meta/VVVV.mat      MATLAB v5: intrinsic_matrix, factor_depth
//! <root>/graspness/scene_XXXX/<camera>/VVVV.npy        float32 [N] or [N, 1] point graspness
//! ```
//!
//! The graspness file follows GSNet's `generate_graspness.py` without outlier removal: one
//! value per valid-depth pixel in row-major order. What is read trains the backbone and the
//! per-point heads (objectness, parallel graspness); GraspNet has no vacuum labels, so runs on
//! this layout use `task = "parallel"`. The refiner's per-seed targets need the dataset's
//! `grasp_label/*.npz` and `collision_label/*` files, which this reader does not parse yet.

use std::path::{Path, PathBuf};

use multigrasp_sim::io::{read_npy, read_png_grey};
use multigrasp_sim::labels::{GRIPPER_BACKGROUND, GRIPPER_PARALLEL};
use rand::Rng;
use rand::seq::index::sample as sample_index;

use crate::config::AugmentConfig;
use crate::data::{TrainSample, augmentation};
use crate::error::{Result, TrainError};

/// Pinhole intrinsics and depth scale of a frame's `meta/VVVV.mat`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GraspNetMeta {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    /// Depth PNG units per metre.
    pub factor_depth: f32,
}

/// One frame as a labelled cloud.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GraspNetFrame {
    /// Camera-frame points of the valid-depth pixels, metres.
    pub points: Vec<[f32; 3]>,
    /// GraspNet object index (label − 1) per point, −1 for background.
    pub object: Vec<i32>,
    pub graspness: Vec<f32>,
}

fn numeric(path: &Path, mat: &matfile::MatFile, name: &str) -> Result<Vec<f64>> {
    let array = mat
        .find_by_name(name)
        .ok_or_else(|| TrainError::format(path, format!("no variable `{name}`")))?;
    Ok(match array.data() {
        matfile::NumericData::Double { real, .. } => real.clone(),
        matfile::NumericData::Single { real, .. } => real.iter().map(|&v| f64::from(v)).collect(),
        other => {
            return Err(TrainError::format(
                path,
                format!("`{name}` has an unsupported type {other:?}"),
            ));
        }
    })
}

/// Reads `intrinsic_matrix` (3×3, column-major in the file) and `factor_depth`.
pub fn read_meta(path: &Path) -> Result<GraspNetMeta> {
    let file = std::fs::File::open(path).map_err(|e| TrainError::io(path, e))?;
    let mat = matfile::MatFile::parse(std::io::BufReader::new(file))
        .map_err(|e| TrainError::format(path, format!("not a MATLAB v5 file: {e:?}")))?;
    let k = numeric(path, &mat, "intrinsic_matrix")?;
    if k.len() != 9 {
        return Err(TrainError::format(path, "`intrinsic_matrix` is not 3×3"));
    }
    let f = numeric(path, &mat, "factor_depth")?;
    let factor = *f
        .first()
        .ok_or_else(|| TrainError::format(path, "`factor_depth` is empty"))?;
    // Column-major: K[r][c] = k[c * 3 + r].
    let meta = GraspNetMeta {
        fx: k[0] as f32,
        fy: k[4] as f32,
        cx: k[6] as f32,
        cy: k[7] as f32,
        factor_depth: factor as f32,
    };
    if !(meta.fx > 0.0 && meta.fy > 0.0 && meta.factor_depth > 0.0)
        || [meta.fx, meta.fy, meta.cx, meta.cy, meta.factor_depth]
            .iter()
            .any(|v| !v.is_finite())
    {
        return Err(TrainError::format(
            path,
            format!("degenerate intrinsics {meta:?}"),
        ));
    }
    Ok(meta)
}

/// A GraspNet-1Billion root and camera (`realsense` or `kinect`).
#[derive(Clone, Debug)]
pub struct GraspNetLayout {
    pub root: PathBuf,
    pub camera: String,
}

impl GraspNetLayout {
    fn scene(&self, scene: u32) -> PathBuf {
        self.root
            .join("scenes")
            .join(format!("scene_{scene:04}"))
            .join(&self.camera)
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
            return Err(TrainError::format(
                &label_path,
                format!("{lw}×{lh}, the depth image is {w}×{h}"),
            ));
        }
        let g_path = self
            .root
            .join("graspness")
            .join(format!("scene_{scene:04}"))
            .join(&self.camera)
            .join(format!("{stem}.npy"));
        let (_, graspness) = read_npy::<f32>(&g_path)?;
        let mut out = GraspNetFrame::default();
        for (i, &d) in depth.iter().enumerate() {
            if d == 0 {
                continue;
            }
            let z = f32::from(d) / meta.factor_depth;
            let (u, v) = ((i % w as usize) as f32, (i / w as usize) as f32);
            out.points.push([
                (u - meta.cx) * z / meta.fx,
                (v - meta.cy) * z / meta.fy,
                z,
            ]);
            out.object.push(i32::from(label[i]) - 1);
        }
        if graspness.len() != out.points.len() {
            return Err(TrainError::format(
                &g_path,
                format!(
                    "{} values for {} valid-depth pixels (expected one per pixel with depth > 0)",
                    graspness.len(),
                    out.points.len()
                ),
            ));
        }
        out.graspness = graspness;
        Ok(out)
    }
}

impl GraspNetFrame {
    /// A training sample of `num_points` points (per-point targets only; no refiner seeds).
    pub fn sample(
        &self,
        num_points: usize,
        augment: &AugmentConfig,
        rng: &mut impl Rng,
    ) -> Result<TrainSample> {
        let n = self.points.len();
        if n == 0 {
            return Err(TrainError::NoData("frame has no valid depth".into()));
        }
        let picked: Vec<usize> = if n <= num_points {
            (0..n).collect()
        } else {
            sample_index(rng, n, num_points).into_vec()
        };
        let a = augmentation(augment, rng);
        let mut s = TrainSample::default();
        for &i in &picked {
            let p = a * nalgebra::Vector3::from(self.points[i]);
            let object = self.object[i] >= 0;
            s.points.push([p.x, p.y, p.z]);
            s.objectness.push(u8::from(object));
            s.parallel_graspness.push(self.graspness[i]);
            s.vacuum_graspness.push(0.0);
            s.gripper.push(if object {
                GRIPPER_PARALLEL
            } else {
                GRIPPER_BACKGROUND
            });
        }
        Ok(s)
    }
}
