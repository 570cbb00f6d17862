//! Depth images to point clouds (pinhole model), workspace crop and deterministic subsampling.
//!
//! Conventions: pixel `(u, v)` = (column, row), camera frame x right, y down, z forward
//! (RealSense / GraspNet). `z = raw / units_per_metre`, `x = (u − cx)·z / fx`,
//! `y = (v − cy)·z / fy`.

use nalgebra::{Isometry3, Point3};
use rand::Rng;
use rand::SeedableRng;
use rand::seq::index;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::Point;
use crate::error::{GeometryError, Result, check_finite, check_positive};

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Checks for a usable camera: positive size and focal lengths, finite principal point.
    pub fn validate(&self) -> Result<()> {
        if self.width == 0 || self.height == 0 {
            return Err(GeometryError::InvalidCount {
                name: "image size",
                value: (self.width as usize) * (self.height as usize),
                reason: "width and height must be ≥ 1",
            });
        }
        check_positive("fx", self.fx)?;
        check_positive("fy", self.fy)?;
        for (name, v) in [("cx", self.cx), ("cy", self.cy)] {
            if !v.is_finite() {
                return Err(GeometryError::InvalidParameter { name, value: v, reason: "must be finite" });
            }
        }
        Ok(())
    }

    /// Number of pixels.
    pub fn num_pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// How raw depth values map to metres and which depths are valid.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthConfig {
    /// Raw units per metre: GraspNet's `factor_depth` (1000 for millimetre PNGs); the inverse of
    /// a RealSense `depth_scale` (0.001 m/unit → 1000).
    pub units_per_metre: f64,
    /// Depths below this are invalid (sensor minimum range), metres.
    pub min_depth_m: f64,
    /// Depths above this are invalid (beyond the workspace or sensor range), metres.
    pub max_depth_m: f64,
}

/// GraspNet / RealSense millimetre depth.
pub const MILLIMETRE_UNITS_PER_METRE: f64 = 1000.0;
/// RealSense D4xx minimum depth is ≈ 0.1–0.3 m; below 0.1 m readings are noise.
pub const DEFAULT_MIN_DEPTH_M: f64 = 0.1;
/// Beyond 3 m a RealSense D4xx error exceeds a centimetre: useless for grasping.
pub const DEFAULT_MAX_DEPTH_M: f64 = 3.0;

impl Default for DepthConfig {
    fn default() -> Self {
        Self { units_per_metre: MILLIMETRE_UNITS_PER_METRE, min_depth_m: DEFAULT_MIN_DEPTH_M, max_depth_m: DEFAULT_MAX_DEPTH_M }
    }
}

impl DepthConfig {
    /// A config from a RealSense-style depth scale in metres per unit.
    pub fn from_metres_per_unit(metres_per_unit: f64) -> Result<Self> {
        check_positive("metres_per_unit", metres_per_unit)?;
        Ok(Self { units_per_metre: 1.0 / metres_per_unit, ..Self::default() })
    }

    fn validate(&self) -> Result<()> {
        check_positive("units_per_metre", self.units_per_metre)?;
        if !(self.min_depth_m.is_finite() && self.min_depth_m >= 0.0) {
            return Err(GeometryError::InvalidParameter {
                name: "min_depth_m", value: self.min_depth_m, reason: "must be finite and ≥ 0"
            });
        }
        if self.max_depth_m.is_nan() || self.max_depth_m <= self.min_depth_m {
            return Err(GeometryError::InvalidParameter {
                name: "max_depth_m",
                value: self.max_depth_m,
                reason: "must exceed min_depth_m",
            });
        }
        Ok(())
    }
}

/// A depth sample type: raw `u16` units or `f32` units (NaN or 0 = no reading).
pub trait DepthPixel: Copy + Send + Sync {
    fn raw(self) -> f64;
}
impl DepthPixel for u16 {
    fn raw(self) -> f64 {
        self as f64
    }
}
impl DepthPixel for f32 {
    fn raw(self) -> f64 {
        self as f64
    }
}

/// A cloud with one point per pixel, row-major; invalid pixels hold `[0, 0, 0]` and `false`.
#[derive(Debug, Clone, PartialEq)]
pub struct OrganizedCloud {
    pub width: u32,
    pub height: u32,
    pub points: Vec<Point>,
    pub valid: Vec<bool>,
}

impl OrganizedCloud {
    /// The valid points and the pixel index (`v·width + u`) of each.
    pub fn valid_points(&self) -> (Vec<Point>, Vec<u32>) {
        let mut pts = Vec::new();
        let mut pix = Vec::new();
        for (i, (p, &ok)) in self.points.iter().zip(&self.valid).enumerate() {
            if ok {
                pts.push(*p);
                pix.push(i as u32);
            }
        }
        (pts, pix)
    }

    /// Number of valid pixels.
    pub fn num_valid(&self) -> usize {
        self.valid.iter().filter(|&&v| v).count()
    }
}

/// Back-projects a row-major depth image into an organised cloud in the camera frame.
pub fn depth_to_cloud<D: DepthPixel>(depth: &[D], intrinsics: &Intrinsics, config: &DepthConfig) -> Result<OrganizedCloud> {
    intrinsics.validate()?;
    config.validate()?;
    if depth.len() != intrinsics.num_pixels() {
        return Err(GeometryError::LengthMismatch { what: "depth image", expected: intrinsics.num_pixels(), actual: depth.len() });
    }
    let w = intrinsics.width as usize;
    let mut points = vec![[0.0f32; 3]; depth.len()];
    let mut valid = vec![false; depth.len()];
    for (i, d) in depth.iter().enumerate() {
        let z = d.raw() / config.units_per_metre;
        if !(z.is_finite() && z >= config.min_depth_m && z <= config.max_depth_m && z > 0.0) {
            continue;
        }
        let (u, v) = ((i % w) as f64, (i / w) as f64);
        points[i] = [((u - intrinsics.cx) * z / intrinsics.fx) as f32, ((v - intrinsics.cy) * z / intrinsics.fy) as f32, z as f32];
        valid[i] = true;
    }
    Ok(OrganizedCloud { width: intrinsics.width, height: intrinsics.height, points, valid })
}

/// Axis-aligned box, metres, bounds inclusive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Aabb {
    pub min: Point,
    pub max: Point,
}

impl Aabb {
    /// Checks finite bounds with `min ≤ max` on every axis.
    pub fn validate(&self) -> Result<()> {
        check_finite(&[self.min, self.max], "workspace box")?;
        if (0..3).any(|a| self.min[a] > self.max[a]) {
            return Err(GeometryError::InvalidParameter {
                name: "workspace box",
                value: f64::NAN,
                reason: "min must not exceed max on any axis",
            });
        }
        Ok(())
    }

    /// Whether `p` lies inside (bounds included).
    #[inline]
    pub fn contains(&self, p: &Point) -> bool {
        (0..3).all(|a| p[a] >= self.min[a] && p[a] <= self.max[a])
    }
}

/// The frame a workspace box is expressed in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CropFrame {
    /// The cloud's own (camera) frame.
    Camera,
    /// The robot base frame; the isometry maps camera coordinates to base coordinates.
    Base { camera_to_base: Isometry3<f32> },
}

/// Indices of the points inside the workspace box, ascending. Non-finite points are dropped.
pub fn crop_indices(points: &[Point], workspace: &Aabb, frame: &CropFrame) -> Result<Vec<u32>> {
    workspace.validate()?;
    let inside = |p: &Point| match frame {
        CropFrame::Camera => workspace.contains(p),
        CropFrame::Base { camera_to_base } => {
            let q = camera_to_base * Point3::new(p[0], p[1], p[2]);
            workspace.contains(&[q.x, q.y, q.z])
        }
    };
    Ok(points.iter().enumerate().filter(|(_, p)| p.iter().all(|c| c.is_finite()) && inside(p)).map(|(i, _)| i as u32).collect())
}

/// GSNet's sampling of `target` indices out of `available`, reproducible from `seed`: without
/// replacement when enough points exist, otherwise every index once plus random repeats.
/// The result is sorted ascending so the sample keeps the input's (pixel) order.
pub fn sample_indices(available: usize, target: usize, seed: u64) -> Result<Vec<u32>> {
    if available == 0 {
        return Err(GeometryError::Empty { what: "cloud to sample" });
    }
    if target == 0 || available > u32::MAX as usize {
        return Err(GeometryError::InvalidCount {
            name: "target",
            value: target,
            reason: "must be ≥ 1 (and the cloud under u32::MAX points)",
        });
    }
    // ChaCha8 is specified bit-for-bit, so a seed reproduces across platforms and rand releases.
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out: Vec<u32> = if available >= target {
        index::sample(&mut rng, available, target).into_iter().map(|i| i as u32).collect()
    } else {
        let mut all: Vec<u32> = (0..available as u32).collect();
        all.extend((0..target - available).map(|_| rng.random_range(0..available as u32)));
        all
    };
    out.sort_unstable();
    Ok(out)
}

/// Gathers `points[indices]`, checking every index.
pub fn gather(points: &[Point], indices: &[u32]) -> Result<Vec<Point>> {
    indices
        .iter()
        .map(|&i| {
            points.get(i as usize).copied().ok_or(GeometryError::IndexOutOfRange { what: "gather", index: i as usize, len: points.len() })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn cam() -> Intrinsics {
        // GraspNet RealSense D435 intrinsics, 1280×720.
        Intrinsics { width: 1280, height: 720, fx: 927.17, fy: 927.37, cx: 651.32, cy: 349.62 }
    }

    #[test]
    fn hand_computed_back_projection() {
        let k = Intrinsics { width: 3, height: 2, fx: 2.0, fy: 4.0, cx: 1.0, cy: 0.5 };
        let depth: [u16; 6] = [1000, 0, 2000, 500, 65535, 1500];
        let c = depth_to_cloud(&depth, &k, &DepthConfig::default()).unwrap();
        assert_eq!(c.valid, vec![true, false, true, true, false, true]);
        assert_eq!(c.points[0], [-0.5, -0.125, 1.0]);
        assert_eq!(c.points[2], [1.0, -0.25, 2.0]);
        assert_eq!(c.points[5], [0.75, 0.1875, 1.5]);
        let (pts, pix) = c.valid_points();
        assert_eq!(pix, vec![0, 2, 3, 5]);
        assert_eq!(pts.len(), 4);
    }

    #[test]
    fn float_depth_with_realsense_scale() {
        let k = Intrinsics { width: 2, height: 1, fx: 1.0, fy: 1.0, cx: 0.0, cy: 0.0 };
        let cfg = DepthConfig::from_metres_per_unit(1.0).unwrap();
        let c = depth_to_cloud(&[0.5f32, f32::NAN], &k, &cfg).unwrap();
        assert_eq!(c.valid, vec![true, false]);
        assert_eq!(c.points[0], [0.0, 0.0, 0.5]);
    }

    #[test]
    fn degenerate_intrinsics_and_sizes_are_errors() {
        let d = vec![0u16; cam().num_pixels()];
        for bad in [
            Intrinsics { fx: 0.0, ..cam() },
            Intrinsics { fy: -1.0, ..cam() },
            Intrinsics { cx: f64::NAN, ..cam() },
            Intrinsics { width: 0, ..cam() },
        ] {
            assert!(depth_to_cloud(&d, &bad, &DepthConfig::default()).is_err());
        }
        assert!(matches!(depth_to_cloud(&d[1..], &cam(), &DepthConfig::default()), Err(GeometryError::LengthMismatch { .. })));
        let bad_cfg = DepthConfig { units_per_metre: 0.0, ..Default::default() };
        assert!(depth_to_cloud(&d, &cam(), &bad_cfg).is_err());
        assert!(DepthConfig::from_metres_per_unit(0.0).is_err());
    }

    #[test]
    fn crop_in_camera_and_base_frames() {
        let pts = [[0.0, 0.0, 0.5], [0.0, 0.0, 1.5], [f32::NAN, 0.0, 0.5], [0.2, 0.0, 0.5]];
        let ws = Aabb { min: [-0.1, -0.1, 0.0], max: [0.1, 0.1, 1.0] };
        assert_eq!(crop_indices(&pts, &ws, &CropFrame::Camera).unwrap(), vec![0]);
        // Base frame 0.5 m behind the camera along z: camera z 0.5 → base z 1.0.
        let t = Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.5), UnitQuaternion::identity());
        let ws_base = Aabb { min: [-0.1, -0.1, 0.9], max: [0.1, 0.1, 1.1] };
        assert_eq!(crop_indices(&pts, &ws_base, &CropFrame::Base { camera_to_base: t }).unwrap(), vec![0]);
        assert!(crop_indices(&pts, &Aabb { min: [1.0; 3], max: [0.0; 3] }, &CropFrame::Camera).is_err());
    }

    #[test]
    fn sampling_is_deterministic_and_gsnet_shaped() {
        let a = sample_indices(1000, 100, 42).unwrap();
        assert_eq!(a, sample_indices(1000, 100, 42).unwrap());
        assert_ne!(a, sample_indices(1000, 100, 43).unwrap());
        let mut u = a.clone();
        u.dedup();
        assert_eq!(u.len(), 100, "without replacement");
        let b = sample_indices(10, 25, 1).unwrap();
        assert_eq!(b.len(), 25);
        assert!((0..10u32).all(|i| b.contains(&i)), "every point kept before repeating");
        assert!(sample_indices(0, 5, 1).is_err());
        assert!(sample_indices(5, 0, 1).is_err());
        assert!(gather(&[[0.0; 3]], &[1]).is_err());
    }
}
