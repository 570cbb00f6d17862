//! Pinhole camera intrinsics in f32 with RealSense D435 presets, projection and unprojection.
//! [`crate::depth`] back-projects whole images (in f64, via [`crate::depth::Intrinsics`]).

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::depth::Intrinsics;
use crate::error::Result;

/// Pinhole intrinsics in pixels; camera frame x right, y down, z forward.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraIntrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

impl CameraIntrinsics {
    /// Checks positive size and focal lengths and a finite principal point.
    pub fn validate(&self) -> Result<()> {
        Intrinsics::from(*self).validate()
    }

    /// GraspNet-1Billion's RealSense D435 colour-aligned intrinsics at 1280×720.
    pub fn realsense_d435_1280x720() -> Self {
        Self { width: 1280, height: 720, fx: 927.17, fy: 927.37, cx: 651.32, cy: 349.62 }
    }

    /// The same camera at 640×360 (half resolution, pixel-centre convention).
    pub fn realsense_d435_640x360() -> Self {
        let full = Self::realsense_d435_1280x720();
        Self {
            width: 640,
            height: 360,
            fx: full.fx / 2.0,
            fy: full.fy / 2.0,
            cx: (full.cx + 0.5) / 2.0 - 0.5,
            cy: (full.cy + 0.5) / 2.0 - 0.5,
        }
    }

    /// Pixel coordinates `(u, v)` of a camera-frame point; `None` behind the camera or for
    /// non-finite input.
    pub fn project(&self, p: &Point3<f32>) -> Option<(f32, f32)> {
        if !(p.z > 0.0 && p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
            return None;
        }
        Some((self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }

    /// Camera-frame point at depth `z` (metres) through pixel `(u, v)`.
    pub fn unproject(&self, u: f32, v: f32, z: f32) -> Point3<f32> {
        Point3::new((u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z)
    }
}

impl From<CameraIntrinsics> for Intrinsics {
    fn from(c: CameraIntrinsics) -> Self {
        Intrinsics { width: c.width, height: c.height, fx: c.fx as f64, fy: c.fy as f64, cx: c.cx as f64, cy: c.cy as f64 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_unproject_roundtrip() {
        let k = CameraIntrinsics::realsense_d435_1280x720();
        k.validate().unwrap();
        let p = k.unproject(100.0, 600.0, 0.7);
        let (u, v) = k.project(&p).unwrap();
        assert!((u - 100.0).abs() < 1e-3 && (v - 600.0).abs() < 1e-3);
        assert!(k.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
        let half = CameraIntrinsics::realsense_d435_640x360();
        half.validate().unwrap();
        assert!((half.cx - 325.41).abs() < 1e-3);
        assert!(CameraIntrinsics { fx: 0.0, ..k }.validate().is_err());
    }
}
