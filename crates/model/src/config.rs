//! Configuration of MultiGraspNet, with the defaults of SPEC §3 (GSNet / EconomicGrasp).
//!
//! Every number that shapes the network or its decoding lives here, with units; the modules
//! read them from the config and never from literals.

use serde::{Deserialize, Serialize};

use crate::error::{ModelError, Result};

/// MinkUNet14D stage widths (SPEC §3): four encoder stages, four decoder stages.
pub const MINKUNET14D_PLANES: [usize; 8] = [32, 64, 128, 256, 192, 192, 192, 192];
/// Width of the stem convolution (MinkUNetBase.INIT_DIM).
pub const MINKUNET_INIT_DIM: usize = 32;
/// Input feature channels: all-ones features of GSNet.
pub const INPUT_CHANNELS: usize = 3;
/// Number of resolution levels of the U-Net (strides 1, 2, 4, 8, 16).
pub const NUM_LEVELS: usize = 5;
/// Kernel size of the stem convolution.
pub const STEM_KERNEL: u32 = 5;
/// Kernel size of the residual blocks.
pub const BLOCK_KERNEL: u32 = 3;
/// Batch-norm epsilon of PyTorch / MinkowskiEngine.
pub const BN_EPSILON: f64 = 1e-5;
/// Batch-norm momentum of PyTorch / MinkowskiEngine.
pub const BN_MOMENTUM: f64 = 0.1;
/// Objectness logits per point (background, object).
pub const OBJECTNESS_CLASSES: usize = 2;
/// Gripper-selector classes per point (background, parallel, vacuum).
pub const SELECTOR_CLASSES: usize = 3;
/// Index of the background class in the selector output.
pub const SELECTOR_BACKGROUND: usize = 0;
/// Index of the parallel class in the selector output.
pub const SELECTOR_PARALLEL: usize = 1;
/// Index of the vacuum class in the selector output.
pub const SELECTOR_VACUUM: usize = 2;
/// Channels of the cylinder-crop SharedMLP (GSNet CloudCrop: [3 + C, 256, 256]).
pub const CROP_MLP_WIDTH: usize = 256;
/// Local coordinates prepended to each grouped feature (normalised xyz).
pub const GROUP_XYZ_CHANNELS: usize = 3;
/// Outputs per (angle, depth) bin of the GSNet SWAD head: score and width.
pub const SWAD_OUTPUTS: usize = 2;

/// Backbone (MinkUNet14D) configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BackboneConfig {
    /// Multiplier on every stage width (1.0 = the published network). Widths are rounded to a
    /// multiple of [`BackboneConfig::WIDTH_ROUND`], never below it.
    pub width_multiplier: f32,
    /// Output feature channels per voxel (GSNet `seed_feat_dim`).
    pub out_channels: usize,
}

impl BackboneConfig {
    /// Widths are rounded to multiples of this, which keeps GEMM tiles full.
    pub const WIDTH_ROUND: usize = 8;

    fn scaled(&self, w: usize) -> usize {
        let r = Self::WIDTH_ROUND as f32;
        let s = ((w as f32 * self.width_multiplier) / r).round() as usize * Self::WIDTH_ROUND;
        s.max(Self::WIDTH_ROUND)
    }

    /// Stage widths after the multiplier.
    pub fn planes(&self) -> [usize; 8] {
        MINKUNET14D_PLANES.map(|w| self.scaled(w))
    }

    /// Stem width after the multiplier.
    pub fn init_dim(&self) -> usize {
        self.scaled(MINKUNET_INIT_DIM)
    }
}

impl Default for BackboneConfig {
    fn default() -> Self {
        Self { width_multiplier: 1.0, out_channels: 512 }
    }
}

/// Cylinder grouping around each parallel seed, in the view-aligned frame (GSNet CloudCrop).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CylinderConfig {
    /// Cylinder radius, metres.
    pub radius_m: f32,
    /// Lower bound along the approach axis, metres.
    pub hmin_m: f32,
    /// Upper bound along the approach axis, metres.
    pub hmax_m: f32,
    /// Samples per cylinder.
    pub num_samples: usize,
}

impl Default for CylinderConfig {
    fn default() -> Self {
        Self { radius_m: 0.05, hmin_m: -0.02, hmax_m: 0.04, num_samples: 16 }
    }
}

/// Seed sampling per gripper: objectness probability × graspness, thresholded, then FPS.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SamplingConfig {
    /// Seeds per gripper per frame (GSNet `M_POINT`).
    pub num_seeds: usize,
    /// Threshold t_p on objectness × parallel graspness.
    pub parallel_threshold: f32,
    /// Threshold t_v on objectness × vacuum graspness.
    pub vacuum_threshold: f32,
}

impl Default for SamplingConfig {
    fn default() -> Self {
        Self { num_seeds: 1024, parallel_threshold: 0.1, vacuum_threshold: 0.1 }
    }
}

/// Parallel refiner: ViewNet, cylinder crop, SWAD head over angle × depth bins.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ParallelRefinerConfig {
    /// Approach views on the Fibonacci sphere.
    pub num_views: usize,
    /// In-plane angle bins over [0, π).
    pub num_angles: usize,
    /// Depth bins, `depth_step_m · (i + 1)`.
    pub num_depths: usize,
    /// Spacing of the depth bins, metres (GSNet: 0.01 → depths 0.01..0.04).
    pub depth_step_m: f32,
    /// Width labels are stored multiplied by this (GSNet trains on width × 10).
    pub width_label_scale: f32,
    /// GSNet enlarges decoded widths by this factor for clearance.
    pub width_margin: f32,
    /// Largest finger opening, metres (GSNet `GRASP_MAX_WIDTH`).
    pub max_width_m: f32,
    pub cylinder: CylinderConfig,
}

impl Default for ParallelRefinerConfig {
    fn default() -> Self {
        Self {
            num_views: 300,
            num_angles: 12,
            num_depths: 4,
            depth_step_m: 0.01,
            width_label_scale: 10.0,
            width_margin: 1.2,
            max_width_m: multigrasp_geometry::grasp::PARALLEL_MAX_WIDTH,
            cylinder: CylinderConfig::default(),
        }
    }
}

/// Vacuum refiner: no learned parameters, surface normals at the seeds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct VacuumRefinerConfig {
    /// Neighbourhood radius of the normal estimate, metres (SuctionNet baseline 0.015).
    pub normal_radius_m: f32,
    /// Most neighbours used per normal.
    pub normal_max_neighbours: usize,
    /// Fewest neighbours for a normal to be trusted; below, the seed is dropped.
    pub normal_min_neighbours: usize,
}

impl Default for VacuumRefinerConfig {
    fn default() -> Self {
        Self { normal_radius_m: 0.015, normal_max_neighbours: 30, normal_min_neighbours: 5 }
    }
}

/// The whole network.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MultiGraspNetConfig {
    /// Points per frame the caller samples to (GSNet 15 000; this product 20 000). Frames may
    /// carry fewer; this is the design point for benchmarks and the server's sampler.
    pub num_points: usize,
    /// Voxel edge, metres.
    pub voxel_size_m: f32,
    pub backbone: BackboneConfig,
    pub sampling: SamplingConfig,
    pub parallel: ParallelRefinerConfig,
    pub vacuum: VacuumRefinerConfig,
}

impl Default for MultiGraspNetConfig {
    fn default() -> Self {
        Self {
            num_points: 20_000,
            voxel_size_m: 0.005,
            backbone: BackboneConfig::default(),
            sampling: SamplingConfig::default(),
            parallel: ParallelRefinerConfig::default(),
            vacuum: VacuumRefinerConfig::default(),
        }
    }
}

/// Upper bounds of the size fields a manifest may carry. A weights file comes from the
/// operator, not the network, but a mistyped or corrupt manifest must fail at load with the
/// field's name instead of allocating for it frame by frame. Each bound is far above any
/// configuration this model trains (the paper's: 20 000 points, 1 024 seeds, 300 views,
/// 12 angles, 4 depths, 64 samples per cylinder).
pub const SIZE_LIMITS: [(&str, usize); 8] = [
    ("num_points", 1_000_000),
    ("backbone.out_channels", 4_096),
    ("sampling.num_seeds", 65_536),
    ("parallel.num_views", 10_000),
    ("parallel.num_angles", 360),
    ("parallel.num_depths", 64),
    ("parallel.cylinder.num_samples", 1_024),
    ("vacuum.normal_max_neighbours", 1_024),
];

fn size_limit(field: &str) -> usize {
    SIZE_LIMITS.iter().find(|(f, _)| *f == field).map_or(usize::MAX, |(_, limit)| *limit)
}

fn invalid(field: &'static str, reason: impl Into<String>) -> ModelError {
    ModelError::InvalidConfig { field, reason: reason.into() }
}

impl MultiGraspNetConfig {
    /// A reduced-width configuration for CPU serving and fast tests.
    pub fn small(width_multiplier: f32) -> Self {
        let mut c = Self::default();
        c.backbone.width_multiplier = width_multiplier;
        c
    }

    /// Checks every field; the modules assume a validated config.
    pub fn validate(&self) -> Result<()> {
        let pos = |field: &'static str, v: f32| {
            if v.is_finite() && v > 0.0 { Ok(()) } else { Err(invalid(field, format!("must be finite and positive, got {v}"))) }
        };
        let nonzero = |field: &'static str, v: usize| {
            let max = size_limit(field);
            if v == 0 {
                Err(invalid(field, "must be at least 1"))
            } else if v > max {
                Err(invalid(field, format!("{v} is above the limit of {max}")))
            } else {
                Ok(())
            }
        };
        nonzero("num_points", self.num_points)?;
        pos("voxel_size_m", self.voxel_size_m)?;
        pos("backbone.width_multiplier", self.backbone.width_multiplier)?;
        if self.backbone.width_multiplier > 8.0 {
            return Err(invalid("backbone.width_multiplier", "at most 8"));
        }
        nonzero("backbone.out_channels", self.backbone.out_channels)?;
        nonzero("sampling.num_seeds", self.sampling.num_seeds)?;
        for (field, t) in [
            ("sampling.parallel_threshold", self.sampling.parallel_threshold),
            ("sampling.vacuum_threshold", self.sampling.vacuum_threshold),
        ] {
            if !(0.0..1.0).contains(&t) {
                return Err(invalid(field, format!("must be in [0, 1), got {t}")));
            }
        }
        let p = &self.parallel;
        nonzero("parallel.num_views", p.num_views)?;
        nonzero("parallel.num_angles", p.num_angles)?;
        nonzero("parallel.num_depths", p.num_depths)?;
        pos("parallel.depth_step_m", p.depth_step_m)?;
        pos("parallel.width_label_scale", p.width_label_scale)?;
        pos("parallel.width_margin", p.width_margin)?;
        pos("parallel.max_width_m", p.max_width_m)?;
        pos("parallel.cylinder.radius_m", p.cylinder.radius_m)?;
        nonzero("parallel.cylinder.num_samples", p.cylinder.num_samples)?;
        if !(p.cylinder.hmin_m < 0.0 && p.cylinder.hmax_m > 0.0) {
            // The seed itself must lie inside its cylinder, so every group is non-empty.
            return Err(invalid("parallel.cylinder", "need hmin_m < 0 < hmax_m"));
        }
        pos("vacuum.normal_radius_m", self.vacuum.normal_radius_m)?;
        nonzero("vacuum.normal_max_neighbours", self.vacuum.normal_max_neighbours)?;
        if self.vacuum.normal_min_neighbours < 3 {
            return Err(invalid("vacuum.normal_min_neighbours", "a plane needs at least 3 points"));
        }
        if self.vacuum.normal_min_neighbours > self.vacuum.normal_max_neighbours {
            // No neighbourhood could ever be large enough: no normals, no cup grasps.
            return Err(invalid("vacuum.normal_min_neighbours", "must be at most vacuum.normal_max_neighbours"));
        }
        Ok(())
    }

    /// Outputs of the map predictor per point: objectness (2), r_p, r_v.
    pub fn graspable_outputs(&self) -> usize {
        OBJECTNESS_CLASSES + 2
    }

    /// Channels of the SWAD head output: (score, width) × angles × depths.
    pub fn swad_outputs(&self) -> usize {
        SWAD_OUTPUTS * self.parallel.num_angles * self.parallel.num_depths
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_match_spec_and_validate() {
        let c = MultiGraspNetConfig::default();
        c.validate().unwrap();
        assert_eq!(c.backbone.planes(), MINKUNET14D_PLANES);
        assert_eq!(c.backbone.init_dim(), 32);
        assert_eq!(c.swad_outputs(), 96);
        let json = serde_json::to_string(&c).unwrap();
        let back: MultiGraspNetConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, c);
        // Missing fields fall back to defaults.
        let partial: MultiGraspNetConfig = serde_json::from_str(r#"{"backbone":{"width_multiplier":0.5}}"#).unwrap();
        assert_eq!(partial.backbone.planes(), [16, 32, 64, 128, 96, 96, 96, 96]);
    }

    #[test]
    fn rejects_bad_fields() {
        let c = MultiGraspNetConfig { voxel_size_m: 0.0, ..Default::default() };
        assert!(matches!(c.validate(), Err(ModelError::InvalidConfig { field: "voxel_size_m", .. })));
        let mut c = MultiGraspNetConfig::default();
        c.parallel.cylinder.hmin_m = 0.01;
        assert!(c.validate().is_err());
    }

    #[test]
    fn sizes_above_their_limits_are_refused_by_name() {
        let defaults = MultiGraspNetConfig::default();
        let set = |field: &str, c: &mut MultiGraspNetConfig, v: usize| match field {
            "num_points" => c.num_points = v,
            "backbone.out_channels" => c.backbone.out_channels = v,
            "sampling.num_seeds" => c.sampling.num_seeds = v,
            "parallel.num_views" => c.parallel.num_views = v,
            "parallel.num_angles" => c.parallel.num_angles = v,
            "parallel.num_depths" => c.parallel.num_depths = v,
            "parallel.cylinder.num_samples" => c.parallel.cylinder.num_samples = v,
            "vacuum.normal_max_neighbours" => c.vacuum.normal_max_neighbours = v,
            other => panic!("no setter for {other}"),
        };
        for (field, limit) in SIZE_LIMITS {
            let mut c = defaults.clone();
            set(field, &mut c, limit);
            assert!(c.validate().is_ok(), "{field} at its limit");
            set(field, &mut c, limit + 1);
            match c.validate() {
                Err(ModelError::InvalidConfig { field: f, reason }) => assert!(f == field && reason.contains("limit"), "{f}: {reason}"),
                other => panic!("{field} above its limit: {other:?}"),
            }
        }
        let mut c = defaults.clone();
        c.vacuum.normal_min_neighbours = c.vacuum.normal_max_neighbours + 1;
        assert!(matches!(c.validate(), Err(ModelError::InvalidConfig { field: "vacuum.normal_min_neighbours", .. })));
    }
}
