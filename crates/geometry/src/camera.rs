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

    /// The same optics at 640×480: the 4:3 centre window (960×720) of the 1280×720 image at
    /// two thirds of its resolution.
    pub fn realsense_d435_640x480() -> Self {
        Self::realsense_d435_1280x720().resampled([160, 0, 960, 720], 640, 480)
    }

    /// The same optics at 848×480: the whole 1280×720 image resampled (0.6625 across,
    /// 0.667 down, so fx and fy differ slightly as in the D435's own 848×480 mode).
    pub fn realsense_d435_848x480() -> Self {
        Self::realsense_d435_1280x720().resampled([0, 0, 1280, 720], 848, 480)
    }

    /// The intrinsics of the window `[x0, y0, w, h]` of this image resampled to
    /// `width`×`height` (pixel-centre convention: pixel u covers [u − 0.5, u + 0.5]).
    pub fn resampled(&self, window: [u32; 4], width: u32, height: u32) -> Self {
        let [x0, y0, w, h] = window.map(|v| v as f32);
        let (sx, sy) = (width as f32 / w, height as f32 / h);
        Self { width, height, fx: self.fx * sx, fy: self.fy * sy, cx: (self.cx + 0.5 - x0) * sx - 0.5, cy: (self.cy + 0.5 - y0) * sy - 0.5 }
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

    #[test]
    fn resampled_modes_see_a_point_where_the_full_image_maps_it() {
        let full = CameraIntrinsics::realsense_d435_1280x720();
        assert_eq!(full.resampled([0, 0, 1280, 720], 640, 360), CameraIntrinsics::realsense_d435_640x360());
        let p = Point3::new(0.05, -0.03, 0.6);
        let (u, v) = full.project(&p).unwrap();
        let (u43, v43) = CameraIntrinsics::realsense_d435_640x480().project(&p).unwrap();
        assert!((u43 - ((u + 0.5 - 160.0) * 2.0 / 3.0 - 0.5)).abs() < 1e-3, "{u43} vs {u}");
        assert!((v43 - ((v + 0.5) * 2.0 / 3.0 - 0.5)).abs() < 1e-3, "{v43} vs {v}");
        let (u848, v848) = CameraIntrinsics::realsense_d435_848x480().project(&p).unwrap();
        assert!((u848 - ((u + 0.5) * 848.0 / 1280.0 - 0.5)).abs() < 1e-3);
        assert!((v848 - ((v + 0.5) * 480.0 / 720.0 - 0.5)).abs() < 1e-3);
        for k in [CameraIntrinsics::realsense_d435_640x480(), CameraIntrinsics::realsense_d435_848x480()] {
            k.validate().unwrap();
        }
    }
}
