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

use std::time::Instant;

use gemm::Parallelism;
use multigrasp_geometry::kernel_map::KernelMap;
use rayon::prelude::*;

use crate::backbone::{BackbonePlan, Stage, StageMap};
use crate::config::{BLOCK_KERNEL, BN_EPSILON, CROP_MLP_WIDTH, GROUP_XYZ_CHANNELS, INPUT_CHANNELS, MultiGraspNetConfig, SELECTOR_CLASSES};
use crate::error::Result;
use crate::geometry::{PreparedBatch, SparseGeometry};
use crate::heads::{GRASPABLE_CONV, GRASPABLE_ROWS, SELECTOR_CONV};
use crate::mat::Mat;
use crate::pipeline::{Groups, NetStages};
use crate::state::StateDict;

/// Rows per rayon task in gathers, scatters and elementwise epilogues.
const ROWS_PER_TASK: usize = 256;
/// Seeds per tile of the crop MLP: 32 × 16 samples × 256 floats = 512 KiB per activation
/// buffer, inside a core's L2.
const CROP_TILE_SEEDS: usize = 32;

fn parallelism() -> Parallelism {
    Parallelism::Rayon(rayon::current_num_threads().max(1))
}

/// The dense GEMM the sparse stages' rates are read against: the shape of a wide decoder
/// layer on ~6 400 voxels (m × k · k × n).
pub const REFERENCE_GEMM: (usize, usize, usize) = (6400, 512, 256);

/// This machine's rate on [`REFERENCE_GEMM`] on the current rayon pool, GFLOP/s (best of 10
/// after a warm-up).
pub fn reference_gemm_gflops() -> f64 {
    let (m, k, n) = REFERENCE_GEMM;
    let a = vec![0.5f32; m * k];
    let b = vec![0.25f32; k * n];
    let mut c = vec![0.0f32; m * n];
    gemm_into(&mut c, &a, &b, m, k, n, false);
    let mut best = f64::MAX;
    for _ in 0..10 {
        let t = std::time::Instant::now();
        gemm_into(&mut c, &a, &b, m, k, n, false);
        best = best.min(t.elapsed().as_secs_f64());
    }
    2.0 * (m * k * n) as f64 / best / 1e9
}

/// `dst (m×n) (+)= lhs (m×k) · rhs (k×n)`, all row-major and contiguous, on all rayon threads.
pub fn gemm_into(dst: &mut [f32], lhs: &[f32], rhs: &[f32], m: usize, k: usize, n: usize, accumulate: bool) {
    gemm_with(dst, lhs, rhs, m, k, n, accumulate, parallelism())
}

/// How a sparse convolution spreads over threads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvStrategy {
    /// Offsets in sequence, each GEMM multi-threaded, parallel gather and scatter.
    RowParallel,
    /// Offsets split into one balanced group per thread, single-threaded GEMMs into a private
    /// accumulator per group, summed at the end (no synchronisation inside the layer).
    OffsetParallel,
}

/// Splits the offsets into `groups` sets of about equal pair counts (largest first, greedy).
fn balance_offsets(map: &KernelMap, groups: usize) -> Vec<Vec<usize>> {
    let mut order: Vec<usize> = (0..map.volume()).filter(|&k| !map.pairs(k).0.is_empty()).collect();
    order.sort_by_key(|&k| std::cmp::Reverse(map.pairs(k).0.len()));
    let mut sets = vec![Vec::new(); groups];
    let mut load = vec![0usize; groups];
    for k in order {
        let g = (0..groups).min_by_key(|&g| load[g]).unwrap_or(0);
        load[g] += map.pairs(k).0.len();
        sets[g].push(k);
    }
    sets
}

fn add_inplace(m: &mut Mat, other: &Mat) {
    let w = ROWS_PER_TASK * m.cols.max(1);
    m.data.par_chunks_mut(w).zip(other.data.par_chunks(w)).for_each(|(a, b)| {
        for (x, y) in a.iter_mut().zip(b) {
            *x += y;
        }
    });
}

#[allow(clippy::too_many_arguments)]
fn gemm_with(dst: &mut [f32], lhs: &[f32], rhs: &[f32], m: usize, k: usize, n: usize, accumulate: bool, par: Parallelism) {
    assert!(dst.len() >= m * n && lhs.len() >= m * k && rhs.len() >= k * n, "gemm operand sizes");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst[..m * n].fill(0.0);
        }
        return;
    }
    // SAFETY: the asserts above bound every access of the row-major operands.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            lhs.as_ptr(),
            1,
            k as isize,
            rhs.as_ptr(),
            1,
            n as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            par,
        )
    }
}

/// A convolution with its batch norm folded in: `y = x ⊛ W + b`.
#[derive(Clone, Debug)]
pub struct FoldedConv {
    pub volume: usize,
    pub cin: usize,
    pub cout: usize,
    /// `[volume][cin][cout]`.
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl FoldedConv {
    /// Sparse kernel `{name}.kernel` (+ bias `{name}.bias` if `has_bias`), then the BN
    /// `{bn}.bn.*` if given.
    fn sparse(s: &StateDict, name: &str, volume: usize, cin: usize, cout: usize, has_bias: bool, bn: Option<&str>) -> Result<Self> {
        let weight = s.fetch(&format!("{name}.kernel"), &[volume, cin, cout])?.to_vec();
        let bias = if has_bias { s.fetch(&format!("{name}.bias"), &[1, cout])?.to_vec() } else { vec![0.0; cout] };
        let conv = Self { volume, cin, cout, weight, bias };
        match bn {
            Some(bn) => conv.fold_bn(s, bn),
            None => Ok(conv),
        }
    }

    /// PyTorch 1×1 conv `{name}.weight` `[out, in, 1…]` (+ `{name}.bias`), then BN.
    fn torch(s: &StateDict, name: &str, cin: usize, cout: usize, has_bias: bool, bn: Option<&str>) -> Result<Self> {
        let w = s.fetch(&format!("{name}.weight"), &[cout, cin])?;
        let mut weight = vec![0.0; cin * cout];
        for o in 0..cout {
            for i in 0..cin {
                weight[i * cout + o] = w[o * cin + i];
            }
        }
        let bias = if has_bias { s.fetch(&format!("{name}.bias"), &[cout])?.to_vec() } else { vec![0.0; cout] };
        let conv = Self { volume: 1, cin, cout, weight, bias };
        match bn {
            Some(bn) => conv.fold_bn(s, bn),
            None => Ok(conv),
        }
    }

    fn fold_bn(mut self, s: &StateDict, bn: &str) -> Result<Self> {
        let c = self.cout;
        let g = s.fetch(&format!("{bn}.bn.weight"), &[c])?;
        let b = s.fetch(&format!("{bn}.bn.bias"), &[c])?;
        let m = s.fetch(&format!("{bn}.bn.running_mean"), &[c])?;
        let v = s.fetch(&format!("{bn}.bn.running_var"), &[c])?;
        let scale: Vec<f32> = (0..c).map(|o| g[o] / (v[o] + BN_EPSILON as f32).sqrt()).collect();
        for row in self.weight.chunks_mut(c) {
            for (w, sc) in row.iter_mut().zip(&scale) {
                *w *= sc;
            }
        }
        for o in 0..c {
            self.bias[o] = (self.bias[o] - m[o]) * scale[o] + b[o];
        }
        Ok(self)
    }

    fn kernel(&self, k: usize) -> &[f32] {
        &self.weight[k * self.cin * self.cout..(k + 1) * self.cin * self.cout]
    }

    /// Multiply-adds of this layer on a map.
    pub fn macs(&self, map: &KernelMap) -> u64 {
        (map.num_pairs() * self.cin * self.cout) as u64
    }

    /// Sparse convolution over `map`: fused gather → GEMM → scatter-add, then bias, with
    /// the default strategy ([`ConvStrategy::OffsetParallel`], faster in `benches/forward.rs`).
    pub fn sparse_forward(&self, x: &Mat, map: &KernelMap) -> Mat {
        self.sparse_forward_with(x, map, ConvStrategy::OffsetParallel)
    }

    /// Sparse convolution with an explicit work split.
    pub fn sparse_forward_with(&self, x: &Mat, map: &KernelMap, strategy: ConvStrategy) -> Mat {
        debug_assert_eq!(x.cols, self.cin);
        debug_assert_eq!(map.volume(), self.volume);
        let mut out = Mat::zeros(map.num_out(), self.cout);
        fill_bias(&mut out, &self.bias);
        let threads = rayon::current_num_threads().max(1);
        match strategy {
            ConvStrategy::OffsetParallel if threads > 1 && map.volume() > 1 => {
                let groups = balance_offsets(map, threads);
                if let Some((first, rest)) = groups.split_first() {
                    // Group 0 accumulates into the output itself (bias included), the others
                    // into private buffers, all at once.
                    let (_, partials) = rayon::join(
                        || self.accumulate(x, map, first, &mut out, Parallelism::None),
                        || {
                            rest.par_iter()
                                .map(|offsets| {
                                    let mut acc = Mat::zeros(map.num_out(), self.cout);
                                    self.accumulate(x, map, offsets, &mut acc, Parallelism::None);
                                    acc
                                })
                                .collect::<Vec<Mat>>()
                        },
                    );
                    for p in &partials {
                        add_inplace(&mut out, p);
                    }
                }
            }
            _ => {
                let all: Vec<usize> = (0..map.volume()).collect();
                self.accumulate(x, map, &all, &mut out, parallelism());
            }
        }
        out
    }

    /// `out += Σ_{k ∈ offsets} scatter(gather(x, in_k) · W_k, out_k)`, one GEMM per offset.
    fn accumulate(&self, x: &Mat, map: &KernelMap, offsets: &[usize], out: &mut Mat, par: Parallelism) {
        let cin = self.cin;
        let max_pairs = offsets.iter().map(|&k| map.pairs(k).0.len()).max().unwrap_or(0);
        let mut gathered = vec![0.0f32; max_pairs * cin];
        let mut product = vec![0.0f32; max_pairs * self.cout];
        let serial = matches!(par, Parallelism::None);
        for &k in offsets {
            let (ins, outs) = map.pairs(k);
            let n = ins.len();
            if n == 0 {
                continue;
            }
            if map.num_in() == map.num_out() && is_identity(ins, outs, map.num_out()) {
                // The centre offset of a submanifold map: GEMM straight into the output.
                gemm_with(&mut out.data, &x.data, self.kernel(k), n, cin, self.cout, true, par);
                continue;
            }
            if serial {
                for (d, &r) in gathered.chunks_mut(cin).zip(ins) {
                    d.copy_from_slice(x.row(r as usize));
                }
            } else {
                gathered[..n * cin].par_chunks_mut(ROWS_PER_TASK * cin).zip(ins.par_chunks(ROWS_PER_TASK)).for_each(|(dst, rows)| {
                    for (d, &r) in dst.chunks_mut(cin).zip(rows) {
                        d.copy_from_slice(x.row(r as usize));
                    }
                });
            }
            gemm_with(&mut product, &gathered, self.kernel(k), n, cin, self.cout, false, par);
            if serial {
                let c = self.cout;
                for (src, &o) in product.chunks(c).zip(outs) {
                    for (d, v) in out.row_mut(o as usize).iter_mut().zip(src) {
                        *d += v;
                    }
                }
            } else {
                scatter_add(out, &product[..n * self.cout], outs);
            }
        }
    }

    /// Dense 1×1 layer on rows: `x·W + b`.
    pub fn dense_forward(&self, x: &Mat) -> Mat {
        debug_assert_eq!(x.cols, self.cin);
        let mut out = Mat::zeros(x.rows, self.cout);
        fill_bias(&mut out, &self.bias);
        gemm_into(&mut out.data, &x.data, &self.weight, x.rows, self.cin, self.cout, true);
        out
    }
}

fn is_identity(ins: &[u32], outs: &[u32], n: usize) -> bool {
    ins.len() == n && ins.iter().zip(outs).enumerate().all(|(j, (&i, &o))| i as usize == j && o as usize == j)
}

fn fill_bias(out: &mut Mat, bias: &[f32]) {
    out.data.par_chunks_mut(ROWS_PER_TASK * bias.len()).for_each(|chunk| {
        for row in chunk.chunks_mut(bias.len()) {
            row.copy_from_slice(bias);
        }
    });
}

/// `out[outs[j]] += product[j]`; `outs` has no repeated row (one kernel offset).
fn scatter_add(out: &mut Mat, product: &[f32], outs: &[u32]) {
    let c = out.cols;
    let rows = out.rows;
    let base = SendPtr(out.data.as_mut_ptr());
    product.par_chunks(ROWS_PER_TASK * c).zip(outs.par_chunks(ROWS_PER_TASK)).for_each(|(src, idx)| {
        let base = &base;
        for (s, &o) in src.chunks(c).zip(idx) {
            let o = o as usize;
            assert!(o < rows, "kernel map row out of range");
            // SAFETY: `o < rows`, and rows are distinct within one offset, so no two
            // tasks write the same row.
            let dst = unsafe { std::slice::from_raw_parts_mut(base.0.add(o * c), c) };
            for (d, v) in dst.iter_mut().zip(s) {
                *d += v;
            }
        }
    });
}

struct SendPtr(*mut f32);
// SAFETY: used only for disjoint row writes in `scatter_add`.
unsafe impl Sync for SendPtr {}
unsafe impl Send for SendPtr {}

fn relu_inplace(m: &mut Mat) {
    m.data.par_chunks_mut(ROWS_PER_TASK * m.cols.max(1)).for_each(|c| {
        for v in c {
            *v = v.max(0.0);
        }
    });
}

fn add_relu_inplace(m: &mut Mat, other: &Mat) {
    let w = ROWS_PER_TASK * m.cols.max(1);
    m.data.par_chunks_mut(w).zip(other.data.par_chunks(w)).for_each(|(a, b)| {
        for (x, y) in a.iter_mut().zip(b) {
            *x = (*x + y).max(0.0);
        }
    });
}

/// Channel concatenation `[a | b]`.
fn concat(a: &Mat, b: &Mat) -> Mat {
    debug_assert_eq!(a.rows, b.rows);
    let c = a.cols + b.cols;
    let mut out = Mat::zeros(a.rows, c);
    out.data.par_chunks_mut(c).enumerate().for_each(|(r, row)| {
        row[..a.cols].copy_from_slice(a.row(r));
        row[a.cols..].copy_from_slice(b.row(r));
    });
    out
}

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

    fn macs(&self, sub: &KernelMap, rows: usize) -> u64 {
        self.conv1.macs(sub) + self.conv2.macs(sub) + self.downsample.as_ref().map_or(0, |d| (rows * d.cin * d.cout) as u64)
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

    /// Multiply-adds per backbone stage on a geometry:
    /// `(stage name, MACs)` — stem, encoder 1..4, decoder 5..8, final.
    pub fn backbone_macs(&self, g: &SparseGeometry) -> Vec<(String, u64)> {
        let rows = |level: usize| g.level_sizes[level];
        self.plan
            .iter()
            .zip(&self.stages)
            .map(|(st, f)| {
                let conv = match st.conv.map {
                    StageMap::Stem => f.conv.macs(&g.stem),
                    StageMap::Down(i) => f.conv.macs(&g.down[i]),
                    StageMap::Up(l) => f.conv.macs(&g.up[l]),
                    StageMap::Pointwise => (rows(st.level) * f.conv.cin * f.conv.cout) as u64,
                };
                let block = f.block.as_ref().map_or(0, |b| b.macs(&g.sub[st.level], rows(st.level)));
                (st.name.clone(), conv + block)
            })
            .collect()
    }

    /// Multiply-adds of the refiner for `seeds` seeds.
    pub fn refiner_macs(&self, seeds: usize) -> u64 {
        let per_seed = self.rotation1.cin * self.rotation1.cout
            + self.rotation2.cin * self.rotation2.cout
            + self.crop0_feat.cin * self.crop0_feat.cout
            + self.num_samples * (GROUP_XYZ_CHANNELS * CROP_MLP_WIDTH + self.crop1.cin * self.crop1.cout)
            + self.swad1.cin * self.swad1.cout
            + self.swad2.cin * self.swad2.cout;
        (seeds * per_seed) as u64
    }
}

/// Two dense layers on the same input side by side.
fn hstack(a: &FoldedConv, b: &FoldedConv) -> FoldedConv {
    let cout = a.cout + b.cout;
    let mut weight = Vec::with_capacity(a.cin * cout);
    for i in 0..a.cin {
        weight.extend_from_slice(&a.weight[i * a.cout..(i + 1) * a.cout]);
        weight.extend_from_slice(&b.weight[i * b.cout..(i + 1) * b.cout]);
    }
    let mut bias = a.bias.clone();
    bias.extend_from_slice(&b.bias);
    FoldedConv { volume: 1, cin: a.cin, cout, weight, bias }
}

fn split_cols(m: &Mat, at: usize) -> (Mat, Mat) {
    let mut a = Vec::with_capacity(m.rows * at);
    let mut b = Vec::with_capacity(m.rows * (m.cols - at));
    for r in 0..m.rows {
        let row = m.row(r);
        a.extend_from_slice(&row[..at]);
        b.extend_from_slice(&row[at..]);
    }
    (Mat::from_vec(m.rows, at, a), Mat::from_vec(m.rows, m.cols - at, b))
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
