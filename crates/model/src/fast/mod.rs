//! Fast CPU inference on plain f32 buffers, numerically the same network as the burn module
//! (tests check they agree):
//!
//! - batch norm (eval) folded into the preceding convolution (`W·γ/σ`, `β − μ·γ/σ`);
//! - sparse convolutions as a fused gather → GEMM (the `gemm` crate, rayon) → scatter-add per
//!   kernel offset; within one offset every output row occurs at most once, so the scatter is
//!   race-free in parallel;
//! - the crop SharedMLP's first layer split by linearity: `[xyz, f]·W = xyz·W_xyz + (f·W_f)`,
//!   where `f·W_f` is computed once per seed instead of once per grouped sample (16×).
//! - the crop MLP and its max-pool in tiles of seeds whose activations fit a core's L2.

mod conv;
mod fold;
mod gemm;
mod macs;
pub mod norm;
mod ops;

use std::time::Instant;

use ::gemm::Parallelism;
use multigrasp_geometry::kernel_map::KernelMap;
use rayon::prelude::*;

use self::fold::hstack;
use self::gemm::gemm_with;
use self::ops::{add_relu_inplace, concat, relu_inplace, split_cols};
use crate::backbone::{BackbonePlan, Stage, StageMap};
use crate::config::{BLOCK_KERNEL, CROP_MLP_WIDTH, GROUP_XYZ_CHANNELS, INPUT_CHANNELS, MultiGraspNetConfig, SELECTOR_CLASSES};
use crate::error::Result;
use crate::geometry::{PreparedBatch, SparseGeometry};
use crate::heads::{GRASPABLE_CONV, GRASPABLE_ROWS, SELECTOR_CONV};
use crate::mat::Mat;
use crate::pipeline::{Groups, NetStages};
use crate::state::StateDict;

pub use self::conv::{ConvGrads, ConvStrategy, FoldedConv, sparse_conv, sparse_conv_backward};
pub use self::gemm::{REFERENCE_GEMM, gemm_into, reference_gemm_gflops};

/// Rows per rayon task in gathers, scatters and elementwise epilogues.
const ROWS_PER_TASK: usize = 256;
/// Seeds per tile of the crop MLP: 32 × 16 samples × 256 floats = 512 KiB per activation
/// buffer, inside a core's L2.
const CROP_TILE_SEEDS: usize = 32;

#[derive(Clone, Debug)]
struct FastBlock {
    conv1: FoldedConv,
    conv2: FoldedConv,
    downsample: Option<FoldedConv>,
}

impl FastBlock {
    fn load(s: &StateDict, prefix: &str, cin: usize, cout: usize) -> Result<Self> {
        let kv = (BLOCK_KERNEL as usize).pow(3);
        Ok(Self {
            conv1: FoldedConv::sparse(s, &format!("{prefix}.conv1"), kv, cin, cout, false, Some(&format!("{prefix}.norm1")))?,
            conv2: FoldedConv::sparse(s, &format!("{prefix}.conv2"), kv, cout, cout, false, Some(&format!("{prefix}.norm2")))?,
            downsample: if cin != cout {
                Some(FoldedConv::sparse(
                    s,
                    &format!("{prefix}.downsample.0"),
                    1,
                    cin,
                    cout,
                    false,
                    Some(&format!("{prefix}.downsample.1")),
                )?)
            } else {
                None
            },
        })
    }

    fn forward(&self, x: &Mat, sub: &KernelMap) -> Mat {
        let mut h = self.conv1.sparse_forward(x, sub);
        relu_inplace(&mut h);
        let mut h = self.conv2.sparse_forward(&h, sub);
        match &self.downsample {
            Some(d) => add_relu_inplace(&mut h, &d.dense_forward(x)),
            None => add_relu_inplace(&mut h, x),
        }
        h
    }
}

/// The folded layers of one backbone [`Stage`].
#[derive(Clone, Debug)]
struct FastStage {
    conv: FoldedConv,
    block: Option<FastBlock>,
}

/// The whole network on plain buffers.
#[derive(Clone, Debug)]
pub struct FastNet {
    /// The backbone's stages ([`BackbonePlan::stages`]) and their folded layers.
    plan: Vec<Stage>,
    stages: Vec<FastStage>,
    /// Map predictor and selector fused into one `[C, 4 + 3]` layer.
    heads: FoldedConv,
    rotation1: FoldedConv,
    rotation2: FoldedConv,
    /// Crop layer 0 split into its xyz rows `[3, 256]` and feature rows `[C, 256]` (BN folded).
    crop0_xyz: Vec<f32>,
    crop0_feat: FoldedConv,
    crop1: FoldedConv,
    swad1: FoldedConv,
    swad2: FoldedConv,
    num_samples: usize,
}

impl FastNet {
    /// Builds from a state dict in GSNet naming (BN statistics folded).
    pub fn from_state(cfg: &MultiGraspNetConfig, s: &StateDict) -> Result<Self> {
        cfg.validate()?;
        let plan = BackbonePlan::new(&cfg.backbone).stages();
        let b = |n: &str| format!("backbone.{n}");
        let mut stages = Vec::with_capacity(plan.len());
        for st in &plan {
            let c = &st.conv;
            let norm = c.norm.as_ref().map(|n| b(n));
            let conv = FoldedConv::sparse(s, &b(&c.name), c.volume(), c.cin, c.cout, c.bias, norm.as_deref())?;
            let block = st.block.as_ref().map(|k| FastBlock::load(s, &b(&k.name), k.cin, k.cout)).transpose()?;
            stages.push(FastStage { conv, block });
        }
        let c = cfg.backbone.out_channels;

        let g = FoldedConv::torch(s, GRASPABLE_CONV, c, GRASPABLE_ROWS, true, None)?;
        let sel = FoldedConv::torch(s, SELECTOR_CONV, c, SELECTOR_CLASSES, true, None)?;
        let heads = hstack(&g, &sel);

        let crop0 =
            FoldedConv::torch(s, "crop.mlps.layer0.conv", GROUP_XYZ_CHANNELS + c, CROP_MLP_WIDTH, false, Some("crop.mlps.layer0.bn"))?;
        let split = GROUP_XYZ_CHANNELS * CROP_MLP_WIDTH;
        let crop0_xyz = crop0.weight[..split].to_vec();
        let crop0_feat =
            FoldedConv { volume: 1, cin: c, cout: CROP_MLP_WIDTH, weight: crop0.weight[split..].to_vec(), bias: crop0.bias.clone() };
        Ok(Self {
            plan,
            stages,
            heads,
            rotation1: FoldedConv::torch(s, "rotation.conv1", c, c, true, None)?,
            rotation2: FoldedConv::torch(s, "rotation.conv2", c, cfg.parallel.num_views, true, None)?,
            crop0_xyz,
            crop0_feat,
            crop1: FoldedConv::torch(s, "crop.mlps.layer1.conv", CROP_MLP_WIDTH, CROP_MLP_WIDTH, false, Some("crop.mlps.layer1.bn"))?,
            swad1: FoldedConv::torch(s, "swad.conv1", CROP_MLP_WIDTH, CROP_MLP_WIDTH, true, None)?,
            swad2: FoldedConv::torch(s, "swad.conv_swad", CROP_MLP_WIDTH, cfg.swad_outputs(), true, None)?,
            num_samples: cfg.parallel.cylinder.num_samples,
        })
    }

    /// Backbone on a geometry: per-voxel features.
    pub fn backbone_forward(&self, g: &SparseGeometry) -> Mat {
        self.backbone_forward_profiled(g).0
    }

    /// [`Self::backbone_forward`] with the wall time of each stage (the stages of
    /// [`Self::backbone_macs`], in milliseconds), for the benchmarks' per-stage tables.
    pub fn backbone_forward_profiled(&self, g: &SparseGeometry) -> (Mat, Vec<(String, f64)>) {
        let mut times = Vec::with_capacity(10);
        let mut clock = Instant::now();
        let mut lap = |name: String, times: &mut Vec<(String, f64)>| {
            let now = Instant::now();
            times.push((name, (now - clock).as_secs_f64() * 1e3));
            clock = now;
        };
        let mut h = Mat::from_vec(g.level_sizes[0], INPUT_CHANNELS, vec![1.0; g.level_sizes[0] * INPUT_CHANNELS]);
        let mut skips: Vec<Option<Mat>> = vec![None; g.level_sizes.len()];
        for (st, f) in self.plan.iter().zip(&self.stages) {
            h = match st.conv.map {
                StageMap::Stem => f.conv.sparse_forward(&h, &g.stem),
                StageMap::Down(i) => f.conv.sparse_forward(&h, &g.down[i]),
                StageMap::Up(l) => f.conv.sparse_forward(&h, &g.up[l]),
                StageMap::Pointwise => f.conv.dense_forward(&h),
            };
            // The BN is folded into the convolution; its ReLU stays.
            if st.conv.norm.is_some() {
                relu_inplace(&mut h);
            }
            if let Some(skip) = st.concat_skip.and_then(|l| skips[l].as_ref()) {
                h = concat(&h, skip);
            }
            if let Some(block) = &f.block {
                h = block.forward(&h, &g.sub[st.level]);
            }
            if st.keeps_skip {
                skips[st.level] = Some(h.clone());
            }
            lap(st.name.clone(), &mut times);
        }
        (h, times)
    }
}

impl NetStages for FastNet {
    fn backbone(&self, batch: &PreparedBatch) -> Result<Mat> {
        Ok(self.backbone_forward(&batch.geometry))
    }

    fn point_heads(&self, features: &Mat) -> Result<(Mat, Mat)> {
        Ok(split_cols(&self.heads.dense_forward(features), GRASPABLE_ROWS))
    }

    fn approach(&self, seed_features: &Mat) -> Result<(Mat, Mat)> {
        let mut res = self.rotation1.dense_forward(seed_features);
        relu_inplace(&mut res);
        Ok((self.rotation2.dense_forward(&res), res))
    }

    fn crop_swad(&self, groups: &Groups) -> Result<Mat> {
        let w = CROP_MLP_WIDTH;
        // Feature part of layer 0 once per seed (bias and BN shift included).
        let per_seed = self.crop0_feat.dense_forward(&groups.seed_features);
        let ns = self.num_samples;
        let seeds = groups.members.len() / ns.max(1);
        debug_assert!(self.crop1.cin == w && self.crop1.cout == w);
        // Layer 0, layer 1 and the max-pool run tile by tile so that a tile's activations
        // (CROP_TILE_SEEDS · samples rows) stay in cache instead of three passes over
        // `seeds · samples · 256` floats; max(relu(v)) = max(0, max(v)), so the pool starts at 0.
        let mut pooled = Mat::zeros(seeds, w);
        pooled.data.par_chunks_mut(CROP_TILE_SEEDS * w).enumerate().for_each(|(t, out)| {
            let first_slot = t * CROP_TILE_SEEDS * ns;
            let rows = out.len() / w * ns;
            let mut h = vec![0.0f32; rows * w];
            for (r, row) in h.chunks_mut(w).enumerate() {
                let slot = first_slot + r;
                row.copy_from_slice(per_seed.row(groups.members[slot] as usize));
                let xyz = groups.local_xyz[slot];
                for (a, &x) in xyz.iter().enumerate() {
                    let wr = &self.crop0_xyz[a * w..(a + 1) * w];
                    for (v, &wv) in row.iter_mut().zip(wr) {
                        *v += x * wv;
                    }
                }
                for v in row.iter_mut() {
                    *v = v.max(0.0);
                }
            }
            let mut y = vec![0.0f32; rows * w];
            for row in y.chunks_mut(w) {
                row.copy_from_slice(&self.crop1.bias);
            }
            gemm_with(&mut y, &h, &self.crop1.weight, rows, w, w, true, Parallelism::None);
            for (seed_out, samples) in out.chunks_mut(w).zip(y.chunks(ns * w)) {
                for sample in samples.chunks(w) {
                    for (o, &v) in seed_out.iter_mut().zip(sample) {
                        *o = o.max(v);
                    }
                }
            }
        });
        let mut x = self.swad1.dense_forward(&pooled);
        relu_inplace(&mut x);
        Ok(self.swad2.dense_forward(&x))
    }
}
