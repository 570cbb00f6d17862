//! Sparse-tensor bookkeeping of one (batched) forward: voxelisation of the frames and every
//! kernel map the U-Net needs, built once and shared by all layers and by both the burn and
//! the fast inference paths.

use std::sync::Arc;

use multigrasp_geometry::Point;
use multigrasp_geometry::kernel_map::{CoordinatePyramid, KernelMap};
use multigrasp_geometry::voxel::Voxelization;

use crate::config::{BLOCK_KERNEL, NUM_LEVELS, STEM_KERNEL};
use crate::error::{ModelError, Result};

/// Kernel maps of MinkUNet14 over one coordinate pyramid (shared, so the trainer's fast
/// operations hold them into the backward without a copy).
#[derive(Debug, Clone)]
pub struct SparseGeometry {
    /// Voxels per level (strides 1, 2, 4, 8, 16).
    pub level_sizes: Vec<usize>,
    /// Submanifold kernel-5 map of level 0 (stem convolution).
    pub stem: Arc<KernelMap>,
    /// Submanifold kernel-3 map of every level (residual blocks).
    pub sub: Vec<Arc<KernelMap>>,
    /// Strided kernel-2 maps, level `l` → `l + 1`.
    pub down: Vec<Arc<KernelMap>>,
    /// Transposed maps, level `l + 1` → `l` (index `l`).
    pub up: Vec<Arc<KernelMap>>,
}

impl SparseGeometry {
    /// Builds the pyramid and maps from a stride-1 voxelisation.
    pub fn new(vox: &Voxelization) -> Result<Self> {
        let pyramid = CoordinatePyramid::new(vox.coords(), NUM_LEVELS)?;
        let mut level_sizes = Vec::with_capacity(NUM_LEVELS);
        let mut sub = Vec::with_capacity(NUM_LEVELS);
        for l in 0..NUM_LEVELS {
            let level = pyramid.level(l).ok_or_else(|| missing("level", l))?;
            level_sizes.push(level.len());
            sub.push(Arc::new(level.submanifold_map(BLOCK_KERNEL)?));
        }
        let base = pyramid.level(0).ok_or_else(|| missing("level", 0))?;
        let stem = Arc::new(base.submanifold_map(STEM_KERNEL)?);
        let mut down = Vec::with_capacity(NUM_LEVELS - 1);
        let mut up = Vec::with_capacity(NUM_LEVELS - 1);
        for l in 0..NUM_LEVELS - 1 {
            let m = pyramid.down_map(l).ok_or_else(|| missing("down map", l))?;
            up.push(Arc::new(m.transposed()));
            down.push(Arc::new(m.clone()));
        }
        Ok(Self { level_sizes, stem, sub, down, up })
    }
}

fn missing(what: &str, l: usize) -> ModelError {
    ModelError::InvalidConfig { field: "backbone", reason: format!("coordinate pyramid lacks {what} {l}") }
}

/// The frames of one forward, voxelised together (frame `b` is batch index `b`).
#[derive(Debug, Clone)]
pub struct PreparedBatch {
    /// Points of every frame, concatenated.
    pub points: Vec<Point>,
    /// Start of each frame in `points`, plus the end.
    pub frame_offsets: Vec<usize>,
    pub voxels: Voxelization,
    pub geometry: SparseGeometry,
}

impl PreparedBatch {
    /// Voxelises the frames and builds the kernel maps. Frames must be non-empty and finite.
    pub fn new(frames: &[&[Point]], voxel_size_m: f32) -> Result<Self> {
        for (frame, f) in frames.iter().enumerate() {
            if f.is_empty() {
                return Err(ModelError::InvalidInput { frame, reason: "no points".into() });
            }
            if let Some(i) = f.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
                return Err(ModelError::InvalidInput { frame, reason: format!("point {i} is not finite") });
            }
        }
        let voxels = Voxelization::batched(frames, voxel_size_m)?;
        let geometry = SparseGeometry::new(&voxels)?;
        let mut frame_offsets = vec![0];
        let mut points = Vec::with_capacity(frames.iter().map(|f| f.len()).sum());
        for f in frames {
            points.extend_from_slice(f);
            frame_offsets.push(points.len());
        }
        Ok(Self { points, frame_offsets, voxels, geometry })
    }

    pub fn num_frames(&self) -> usize {
        self.frame_offsets.len() - 1
    }

    /// Point-index range of frame `b`.
    pub fn frame_range(&self, b: usize) -> std::ops::Range<usize> {
        self.frame_offsets[b]..self.frame_offsets[b + 1]
    }
}
