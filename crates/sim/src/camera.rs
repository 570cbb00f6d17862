//! RealSense-D435-like depth camera: pinhole intrinsics, viewpoint sampling, ray-cast depth
//! with a noise model, and the instance segmentation image.
use crate::raycast::{HitTarget, SceneRaycaster};
use crate::scene::Scene;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics (OpenCV convention, x = (u − cx) z / fx), shared with the geometry crate.
pub use multigrasp_geometry::camera::CameraIntrinsics;

/// The RealSense D435 depth modes the dataset renders.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
pub enum CameraKind {
    /// 1280×720, GraspNet-1Billion RealSense calibration.
    #[value(name = "realsense_1280x720")]
    #[serde(rename = "realsense_1280x720")]
    Realsense1280x720,
    /// 640×360, the same optics binned 2×2.
    #[value(name = "realsense_640x360")]
    #[serde(rename = "realsense_640x360")]
    Realsense640x360,
    /// 640×480, the 4:3 centre of the same optics.
    #[value(name = "realsense_640x480")]
    #[serde(rename = "realsense_640x480")]
    Realsense640x480,
    /// 848×480, the same optics resampled.
    #[value(name = "realsense_848x480")]
    #[serde(rename = "realsense_848x480")]
    Realsense848x480,
}

impl CameraKind {
    pub fn name(self) -> &'static str {
        match self {
            CameraKind::Realsense1280x720 => "realsense_1280x720",
            CameraKind::Realsense640x360 => "realsense_640x360",
            CameraKind::Realsense640x480 => "realsense_640x480",
            CameraKind::Realsense848x480 => "realsense_848x480",
        }
    }
    /// GraspNet-1Billion's RealSense calibration (the geometry crate's constructors).
    pub fn intrinsics(self) -> CameraIntrinsics {
        match self {
            CameraKind::Realsense1280x720 => CameraIntrinsics::realsense_d435_1280x720(),
            CameraKind::Realsense640x360 => CameraIntrinsics::realsense_d435_640x360(),
            CameraKind::Realsense640x480 => CameraIntrinsics::realsense_d435_640x480(),
            CameraKind::Realsense848x480 => CameraIntrinsics::realsense_d435_848x480(),
        }
    }
}

/// Depth noise of a structured-light stereo camera.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CameraNoiseModel {
    /// Depth standard deviation σ(z) = `sigma_base` + `sigma_quadratic` · z², m (D435 RMS
    /// error grows with the square of the distance; ≈ 1.2 mm at 0.6 m).
    pub sigma_base: f32,
    pub sigma_quadratic: f32,
    /// Depth quantisation step, m (the uint16 PNG stores millimetres).
    pub quantisation: f32,
    /// A pixel is on a depth edge when a 4-neighbour differs by more than this, m.
    pub edge_jump: f32,
    /// Probability that an edge pixel returns no depth.
    pub edge_dropout: f32,
    /// Incidence angles (between the ray and the surface normal) above `grazing_start_deg`
    /// lose depth with probability rising linearly to 1 at `grazing_full_deg`.
    pub grazing_start_deg: f32,
    pub grazing_full_deg: f32,
    /// Probability of a dropout anywhere.
    pub random_dropout: f32,
    /// Valid depth range of the sensor, m.
    pub min_depth: f32,
    pub max_depth: f32,
}

impl Default for CameraNoiseModel {
    fn default() -> Self {
        CameraNoiseModel {
            sigma_base: 0.0005,
            sigma_quadratic: 0.002,
            quantisation: 0.001,
            edge_jump: 0.01,
            edge_dropout: 0.5,
            grazing_start_deg: 70.0,
            grazing_full_deg: 85.0,
            random_dropout: 0.002,
            min_depth: 0.2,
            max_depth: 2.0,
        }
    }
}

impl CameraNoiseModel {
    /// A camera without noise or dropouts (for tests and ground-truth renders).
    pub fn noiseless() -> Self {
        CameraNoiseModel {
            sigma_base: 0.0,
            sigma_quadratic: 0.0,
            edge_dropout: 0.0,
            grazing_start_deg: 90.0,
            grazing_full_deg: 91.0,
            random_dropout: 0.0,
            ..Self::default()
        }
    }
}

/// Viewpoint sampling around the scene.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CameraPlacement {
    /// Camera distance from the look-at point, m.
    pub min_distance: f32,
    pub max_distance: f32,
    /// Largest angle between the optical axis and straight down, degrees.
    pub max_tilt_deg: f32,
    /// The look-at point is jittered within this radius of the table centre, m.
    pub target_jitter: f32,
}

impl Default for CameraPlacement {
    fn default() -> Self {
        CameraPlacement { min_distance: 0.5, max_distance: 0.8, max_tilt_deg: 35.0, target_jitter: 0.04 }
    }
}

impl CameraPlacement {
    /// The wide world's viewpoints: 0.35-1.5 m from the look-at point, tilted up to 60°.
    pub fn wide() -> Self {
        CameraPlacement { min_distance: 0.35, max_distance: 1.5, max_tilt_deg: 60.0, ..CameraPlacement::default() }
    }

    /// Camera → world pose (OpenCV camera axes: x right, y down, z forward).
    pub fn sample<R: Rng>(&self, rng: &mut R) -> Isometry3<f32> {
        let d = rng.random_range(self.min_distance..=self.max_distance);
        let tilt = rng.random_range(0.0..=self.max_tilt_deg.to_radians());
        let az = rng.random_range(0.0..std::f32::consts::TAU);
        let jitter_r = self.target_jitter * rng.random::<f32>().sqrt();
        let jitter_a = rng.random_range(0.0..std::f32::consts::TAU);
        let target = Point3::new(jitter_r * jitter_a.cos(), jitter_r * jitter_a.sin(), 0.0);
        let eye = target + Vector3::new(tilt.sin() * az.cos(), tilt.sin() * az.sin(), tilt.cos()) * d;
        let roll = rng.random_range(-0.3f32..0.3);
        look_at(&eye, &target, az + std::f32::consts::PI + roll)
    }
}

/// Camera pose looking from `eye` at `target`; `up_azimuth` orients the image's up direction.
pub fn look_at(eye: &Point3<f32>, target: &Point3<f32>, up_azimuth: f32) -> Isometry3<f32> {
    let z = (target - eye).normalize();
    let hint = Vector3::new(up_azimuth.cos(), up_azimuth.sin(), 0.0);
    // Image "down" (y) is the hint projected off the optical axis.
    let mut y = hint - z * z.dot(&hint);
    if y.norm() < 1e-6 {
        y = crate::math::any_orthogonal(&z);
    }
    let y = y.normalize();
    let x = y.cross(&z);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(Translation3::from(eye.coords), UnitQuaternion::from_rotation_matrix(&r))
}

/// One rendered view.
#[derive(Clone, Debug)]
pub struct Frame {
    pub camera: CameraKind,
    pub intrinsics: CameraIntrinsics,
    /// Camera → world.
    pub camera_pose: Isometry3<f32>,
    /// Depth in millimetres (0 = no return), row-major.
    pub depth_mm: Vec<u16>,
    /// Segmentation: 0 = table/background, otherwise library object id + 1 (GraspNet
    /// convention). Rendered without noise, so dropped pixels keep their label.
    pub label: Vec<u16>,
    /// Noise-free depth in metres (0 = miss), for labels.
    pub clean_depth: Vec<f32>,
}

impl Frame {
    /// Camera-frame point of pixel (u, v) with depth z.
    pub fn unproject(&self, u: usize, v: usize, z: f32) -> Point3<f32> {
        let k = &self.intrinsics;
        Point3::new((u as f32 - k.cx) * z / k.fx, (v as f32 - k.cy) * z / k.fy, z)
    }
}

/// Renders depth and segmentation of `scene` from `camera_pose`. Deterministic in `seed`.
pub fn render(scene: &Scene, camera: CameraKind, camera_pose: &Isometry3<f32>, noise: &CameraNoiseModel, seed: u64) -> Frame {
    let k = camera.intrinsics();
    let (w, h) = (k.width as usize, k.height as usize);
    let caster = SceneRaycaster::new(scene);
    let origin = Point3::from(camera_pose.translation.vector);
    // Per pixel: clean depth, label, cosine of incidence.
    let rows: Vec<Vec<(f32, u16, f32)>> = (0..h)
        .into_par_iter()
        .map(|v| {
            (0..w)
                .map(|u| {
                    let dir_cam = Vector3::new((u as f32 - k.cx) / k.fx, (v as f32 - k.cy) / k.fy, 1.0);
                    let scale = dir_cam.norm();
                    let dir = camera_pose.rotation * (dir_cam / scale);
                    match caster.cast(&origin, &dir, noise.max_depth * scale * 1.5) {
                        Some(hit) => {
                            let z = hit.toi / scale;
                            let label = match hit.target {
                                HitTarget::Table => 0,
                                HitTarget::Object(i) => u16::try_from(scene.objects[i].model.id + 1).unwrap_or(u16::MAX),
                            };
                            (z, label, hit.normal.dot(&-dir).abs())
                        }
                        None => (0.0, 0, 1.0),
                    }
                })
                .collect()
        })
        .collect();
    let clean: Vec<f32> = rows.iter().flat_map(|r| r.iter().map(|p| p.0)).collect();
    let label: Vec<u16> = rows.iter().flat_map(|r| r.iter().map(|p| p.1)).collect();
    let cos_inc: Vec<f32> = rows.iter().flat_map(|r| r.iter().map(|p| p.2)).collect();
    let cos_start = noise.grazing_start_deg.to_radians().cos();
    let cos_full = noise.grazing_full_deg.to_radians().cos();
    let depth_mm: Vec<u16> = (0..h)
        .into_par_iter()
        .flat_map_iter(|v| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (v as u64).wrapping_mul(0x2545_F491_4F6C_DD1D));
            let clean = &clean;
            let cos_inc = &cos_inc;
            (0..w)
                .map(move |u| {
                    let i = v * w + u;
                    let z = clean[i];
                    if z < noise.min_depth || z > noise.max_depth {
                        return 0u16;
                    }
                    let edge = [(0i64, 1i64), (0, -1), (1, 0), (-1, 0)].iter().any(|(du, dv)| {
                        let (uu, vv) = (u as i64 + du, v as i64 + dv);
                        uu >= 0
                            && vv >= 0
                            && (uu as usize) < w
                            && (vv as usize) < h
                            && (clean[vv as usize * w + uu as usize] - z).abs() > noise.edge_jump
                    });
                    let c = cos_inc[i];
                    let p_graze = if c >= cos_start { 0.0 } else { ((cos_start - c) / (cos_start - cos_full).max(1e-6)).min(1.0) };
                    let p_drop = 1.0 - (1.0 - noise.random_dropout) * (1.0 - p_graze) * (1.0 - if edge { noise.edge_dropout } else { 0.0 });
                    if rng.random::<f32>() < p_drop {
                        return 0;
                    }
                    let sigma = noise.sigma_base + noise.sigma_quadratic * z * z;
                    let zn = if sigma > 0.0 { Normal::new(z, sigma).map_or(z, |d| d.sample(&mut rng)) } else { z };
                    let q = noise.quantisation.max(1e-6);
                    let mm = ((zn / q).round() * q * 1000.0).round();
                    mm.clamp(0.0, u16::MAX as f32) as u16
                })
                .collect::<Vec<_>>()
        })
        .collect();
    Frame { camera, intrinsics: k, camera_pose: *camera_pose, depth_mm, label, clean_depth: clean }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objects::ObjectLibrary;
    use crate::scene::{SceneConfig, SceneSplit};

    #[test]
    fn top_down_render_sees_table_and_objects() {
        let lib = ObjectLibrary::standard().unwrap();
        let scene = Scene::generate(&lib, SceneSplit::Train, &SceneConfig::default(), 3).unwrap();
        let pose = look_at(&Point3::new(0.0, 0.0, 0.6), &Point3::origin(), 0.0);
        let f = render(&scene, CameraKind::Realsense640x360, &pose, &CameraNoiseModel::noiseless(), 1);
        let k = f.intrinsics;
        // Centre pixels: table at 0.6 m unless an object is there.
        let n_obj = f.label.iter().filter(|&&l| l > 0).count();
        assert!(n_obj > 1000, "{n_obj}");
        let table_px: Vec<usize> = (0..f.label.len()).filter(|&i| f.label[i] == 0 && f.depth_mm[i] > 0).collect();
        assert!(!table_px.is_empty());
        for &i in table_px.iter().take(2000) {
            // A table pixel unprojects to z ≈ 0 in the world.
            let (u, v) = (i % k.width as usize, i / k.width as usize);
            let p = pose * f.unproject(u, v, f.depth_mm[i] as f32 / 1000.0);
            assert!(p.z.abs() < 0.0015, "table point at z={}", p.z);
        }
        // Noisy render is deterministic and has dropouts.
        let a = render(&scene, CameraKind::Realsense640x360, &pose, &CameraNoiseModel::default(), 5);
        let b = render(&scene, CameraKind::Realsense640x360, &pose, &CameraNoiseModel::default(), 5);
        assert_eq!(a.depth_mm, b.depth_mm);
        let valid_clean = f.depth_mm.iter().filter(|&&d| d > 0).count();
        let valid_noisy = a.depth_mm.iter().filter(|&&d| d > 0).count();
        assert!(valid_noisy < valid_clean);
    }
}
