//! Folded convolutions on plain buffers: the sparse gather → GEMM → scatter-add forward, its
//! thread strategies, and the dense 1×1 forward.

use gemm::Parallelism;
use multigrasp_geometry::kernel_map::KernelMap;
use rayon::prelude::*;

use super::ROWS_PER_TASK;
use super::gemm::{gemm_at_b, gemm_into, gemm_with, parallelism};
use super::ops::add_inplace;
use crate::mat::Mat;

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

/// Which way a convolution runs over its kernel map.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Pass {
    /// Rows gathered at each offset's input rows, scattered to its output rows.
    Forward,
    /// Rows gathered at the output rows, scattered to the input rows: the input gradient.
    Transposed,
}

impl Pass {
    /// Offset `k`'s (gathered, scattered) rows.
    fn pairs(self, map: &KernelMap, k: usize) -> (&[u32], &[u32]) {
        let (ins, outs) = map.pairs(k);
        match self {
            Pass::Forward => (ins, outs),
            Pass::Transposed => (outs, ins),
        }
    }

    /// Rows of the result.
    fn rows(self, map: &KernelMap) -> usize {
        match self {
            Pass::Forward => map.num_out(),
            Pass::Transposed => map.num_in(),
        }
    }
}

/// The kernels a pass multiplies by: `[volume][rows][cols]`, row-major.
#[derive(Clone, Copy)]
struct Kernels<'a> {
    data: &'a [f32],
    rows: usize,
    cols: usize,
}

impl Kernels<'_> {
    fn get(&self, k: usize) -> &[f32] {
        let size = self.rows * self.cols;
        &self.data[k * size..(k + 1) * size]
    }
}

/// Borrowed row-major rows (a [`Mat`]'s, or a tensor's storage).
#[derive(Clone, Copy)]
struct Rows<'a> {
    data: &'a [f32],
    cols: usize,
}

impl<'a> Rows<'a> {
    fn of(m: &'a Mat) -> Self {
        Self { data: &m.data, cols: m.cols }
    }

    fn row(&self, r: usize) -> &'a [f32] {
        &self.data[r * self.cols..(r + 1) * self.cols]
    }
}

/// `out += Σ_k scatter(gather(x, src_k) · K_k, dst_k)` with the rows of `pass`, spread over
/// threads as `strategy` says.
fn convolve(x: Rows<'_>, map: &KernelMap, pass: Pass, kernels: Kernels<'_>, out: &mut Mat, strategy: ConvStrategy) {
    debug_assert_eq!((x.cols, out.cols, out.rows), (kernels.rows, kernels.cols, pass.rows(map)));
    let threads = rayon::current_num_threads().max(1);
    match strategy {
        ConvStrategy::OffsetParallel if threads > 1 && map.volume() > 1 => {
            let groups = balance_offsets(map, threads);
            if let Some((first, rest)) = groups.split_first() {
                // Group 0 accumulates into the output itself (bias included), the others
                // into private buffers, all at once.
                let (rows, cols) = (out.rows, out.cols);
                let (_, partials) = rayon::join(
                    || accumulate(x, map, pass, kernels, first, out, Parallelism::None),
                    || {
                        rest.par_iter()
                            .map(|offsets| {
                                let mut acc = Mat::zeros(rows, cols);
                                accumulate(x, map, pass, kernels, offsets, &mut acc, Parallelism::None);
                                acc
                            })
                            .collect::<Vec<Mat>>()
                    },
                );
                for p in &partials {
                    add_inplace(out, p);
                }
            }
        }
        _ => {
            let all: Vec<usize> = (0..map.volume()).collect();
            accumulate(x, map, pass, kernels, &all, out, parallelism());
        }
    }
}

/// `out += Σ_{k ∈ offsets} scatter(gather(x, src_k) · K_k, dst_k)`, one GEMM per offset.
fn accumulate(x: Rows<'_>, map: &KernelMap, pass: Pass, kernels: Kernels<'_>, offsets: &[usize], out: &mut Mat, par: Parallelism) {
    let (cin, cout) = (kernels.rows, kernels.cols);
    let max_pairs = offsets.iter().map(|&k| map.pairs(k).0.len()).max().unwrap_or(0);
    let mut gathered = vec![0.0f32; max_pairs * cin];
    let mut product = vec![0.0f32; max_pairs * cout];
    let serial = matches!(par, Parallelism::None);
    for &k in offsets {
        let (src, dst) = pass.pairs(map, k);
        let n = src.len();
        if n == 0 {
            continue;
        }
        if map.num_in() == map.num_out() && is_identity(src, dst, map.num_out()) {
            // The centre offset of a submanifold map: GEMM straight into the output.
            gemm_with(&mut out.data, x.data, kernels.get(k), n, cin, cout, true, par);
            continue;
        }
        gather(x, src, &mut gathered[..n * cin], serial);
        gemm_with(&mut product, &gathered, kernels.get(k), n, cin, cout, false, par);
        if serial {
            for (s, &o) in product.chunks(cout).zip(dst) {
                for (d, v) in out.row_mut(o as usize).iter_mut().zip(s) {
                    *d += v;
                }
            }
        } else {
            scatter_add(out, &product[..n * cout], dst);
        }
    }
}

/// Rows `rows` of `x` into `dst`, in order.
fn gather(x: Rows<'_>, rows: &[u32], dst: &mut [f32], serial: bool) {
    let c = x.cols;
    if serial {
        for (d, &r) in dst.chunks_mut(c).zip(rows) {
            d.copy_from_slice(x.row(r as usize));
        }
    } else {
        dst.par_chunks_mut(ROWS_PER_TASK * c).zip(rows.par_chunks(ROWS_PER_TASK)).for_each(|(dst, rows)| {
            for (d, &r) in dst.chunks_mut(c).zip(rows) {
                d.copy_from_slice(x.row(r as usize));
            }
        });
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
    fn kernels(&self) -> Kernels<'_> {
        Kernels { data: &self.weight, rows: self.cin, cols: self.cout }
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
        convolve(Rows::of(x), map, Pass::Forward, self.kernels(), &mut out, strategy);
        out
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

/// The sparse convolution the trainer differentiates, without bias: `y = x ⊛ W` for rows
/// `x` `[num_in][cin]` and a kernel `weight` `[volume][cin][cout]`; `[num_out][cout]`.
pub fn sparse_conv(x: &[f32], weight: &[f32], cin: usize, cout: usize, map: &KernelMap) -> Vec<f32> {
    debug_assert_eq!((x.len(), weight.len()), (map.num_in() * cin, map.volume() * cin * cout));
    let mut out = Mat::zeros(map.num_out(), cout);
    let kernels = Kernels { data: weight, rows: cin, cols: cout };
    convolve(Rows { data: x, cols: cin }, map, Pass::Forward, kernels, &mut out, ConvStrategy::OffsetParallel);
    out.data
}

/// Gradient of [`sparse_conv`] at its input, `[num_in][cin]` from `gy` `[num_out][cout]`:
/// the map run backwards with each offset's kernel transposed. Within one offset an input
/// row occurs at most once too, so the scatter stays race-free.
pub fn sparse_conv_input_grad(gy: &[f32], weight: &[f32], cin: usize, cout: usize, map: &KernelMap) -> Vec<f32> {
    debug_assert_eq!((gy.len(), weight.len()), (map.num_out() * cout, map.volume() * cin * cout));
    let mut transposed = vec![0.0f32; weight.len()];
    for (w, t) in weight.chunks(cin * cout).zip(transposed.chunks_mut(cin * cout)) {
        for i in 0..cin {
            for o in 0..cout {
                t[o * cin + i] = w[i * cout + o];
            }
        }
    }
    let mut gx = Mat::zeros(map.num_in(), cin);
    let kernels = Kernels { data: &transposed, rows: cout, cols: cin };
    convolve(Rows { data: gy, cols: cout }, map, Pass::Transposed, kernels, &mut gx, ConvStrategy::OffsetParallel);
    gx.data
}

/// Gradient of [`sparse_conv`] at its kernel, `[volume][cin][cout]`:
/// `dW_k = gather(x, in_k)ᵀ · gather(gy, out_k)`; the offsets run in parallel, each on one
/// thread.
pub fn sparse_conv_weight_grad(x: &[f32], gy: &[f32], cin: usize, cout: usize, map: &KernelMap) -> Vec<f32> {
    debug_assert_eq!((x.len(), gy.len()), (map.num_in() * cin, map.num_out() * cout));
    let (x, gy) = (Rows { data: x, cols: cin }, Rows { data: gy, cols: cout });
    let mut grad = vec![0.0f32; map.volume() * cin * cout];
    if cin * cout == 0 {
        return grad;
    }
    grad.par_chunks_mut(cin * cout).enumerate().for_each(|(k, dw)| {
        let (ins, outs) = map.pairs(k);
        let n = ins.len();
        if n == 0 {
            return;
        }
        if map.num_in() == map.num_out() && is_identity(ins, outs, map.num_out()) {
            gemm_at_b(dw, x.data, gy.data, n, cin, cout, Parallelism::None);
            return;
        }
        let mut gx = vec![0.0f32; n * cin];
        let mut gg = vec![0.0f32; n * cout];
        gather(x, ins, &mut gx, true);
        gather(gy, outs, &mut gg, true);
        gemm_at_b(dw, &gx, &gg, n, cin, cout, Parallelism::None);
    });
    grad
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

/// `out[outs[j]] += product[j]`; `outs` has no repeated row (one kernel offset, either
/// direction).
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
