//! Folded convolutions on plain buffers: the sparse gather → GEMM → scatter-add forward, its
//! thread strategies, and the dense 1×1 forward.

use gemm::Parallelism;
use multigrasp_geometry::kernel_map::KernelMap;
use rayon::prelude::*;

use super::ROWS_PER_TASK;
use super::gemm::{gemm_a_bt, gemm_at_b, gemm_into, gemm_with, parallelism};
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

/// The kernels of a convolution: `[volume][rows][cols]`, row-major.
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

/// `out += Σ_k scatter(gather(x, in_k) · K_k, out_k)`, spread over threads as `strategy` says.
fn convolve(x: Rows<'_>, map: &KernelMap, kernels: Kernels<'_>, out: &mut Mat, strategy: ConvStrategy) {
    debug_assert_eq!((x.cols, out.cols, out.rows), (kernels.rows, kernels.cols, map.num_out()));
    let threads = rayon::current_num_threads().max(1);
    match strategy {
        ConvStrategy::OffsetParallel if threads > 1 && map.volume() > 1 => {
            let groups = balance_offsets(map, threads);
            if let Some((first, rest)) = groups.split_first() {
                // Group 0 accumulates into the output itself (bias included), the others
                // into private buffers, all at once.
                let (rows, cols) = (out.rows, out.cols);
                let (_, partials) = rayon::join(
                    || accumulate(x, map, kernels, first, out, Parallelism::None),
                    || {
                        rest.par_iter()
                            .map(|offsets| {
                                let mut acc = Mat::zeros(rows, cols);
                                accumulate(x, map, kernels, offsets, &mut acc, Parallelism::None);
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
            accumulate(x, map, kernels, &all, out, parallelism());
        }
    }
}

/// `out += Σ_{k ∈ offsets} scatter(gather(x, in_k) · K_k, out_k)`, one GEMM per offset.
fn accumulate(x: Rows<'_>, map: &KernelMap, kernels: Kernels<'_>, offsets: &[usize], out: &mut Mat, par: Parallelism) {
    let (cin, cout) = (kernels.rows, kernels.cols);
    let max_pairs = offsets.iter().map(|&k| map.pairs(k).0.len()).max().unwrap_or(0);
    let mut gathered = vec![0.0f32; max_pairs * cin];
    let mut product = vec![0.0f32; max_pairs * cout];
    let serial = matches!(par, Parallelism::None);
    for &k in offsets {
        let (src, dst) = map.pairs(k);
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
        convolve(Rows::of(x), map, self.kernels(), &mut out, strategy);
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
    convolve(Rows { data: x, cols: cin }, map, kernels, &mut out, ConvStrategy::OffsetParallel);
    out.data
}

/// Which gradients [`sparse_conv_backward`] computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGrads {
    /// At the input rows.
    pub input: bool,
    /// At the kernel.
    pub kernel: bool,
}

/// Gradients of [`sparse_conv`] from `gy` `[num_out][cout]`: at its input, `[num_in][cin]`
/// (the map run backwards, each offset's kernel transposed, read through strides), and at its
/// kernel, `[volume][cin][cout]` (`dW_k = gather(x, in_k)ᵀ · gather(gy, out_k)`); empty where
/// `want` says no. One pass over the offsets gathers each offset's `gy` rows once for both.
/// The offsets are split into one balanced group per thread; a group sums its input gradient
/// in a private buffer (within one offset an input row occurs at most once), and the buffers
/// are added at the end.
#[allow(clippy::too_many_arguments)]
pub fn sparse_conv_backward(
    x: &[f32],
    gy: &[f32],
    weight: &[f32],
    cin: usize,
    cout: usize,
    map: &KernelMap,
    want: ConvGrads,
) -> (Vec<f32>, Vec<f32>) {
    debug_assert_eq!((x.len(), gy.len(), weight.len()), (map.num_in() * cin, map.num_out() * cout, map.volume() * cin * cout));
    let (x, gy) = (Rows { data: x, cols: cin }, Rows { data: gy, cols: cout });
    let kernels = Kernels { data: weight, rows: cin, cols: cout };
    let groups: Vec<Vec<usize>> = balance_offsets(map, rayon::current_num_threads().max(1)).into_iter().filter(|g| !g.is_empty()).collect();
    let parts: Vec<OffsetGrads> = groups.par_iter().map(|offsets| backward_offsets(x, gy, kernels, map, offsets, want)).collect();
    let mut dx: Option<Mat> = None;
    let mut dw = vec![0.0f32; if want.kernel { map.volume() * cin * cout } else { 0 }];
    for part in parts {
        if let Some(p) = part.dx {
            match dx.as_mut() {
                Some(sum) => add_inplace(sum, &p),
                None => dx = Some(p),
            }
        }
        for (k, g) in part.dw {
            dw[k * cin * cout..(k + 1) * cin * cout].copy_from_slice(&g);
        }
    }
    let dx = match (want.input, dx) {
        (true, Some(m)) => m.data,
        (true, None) => vec![0.0; map.num_in() * cin],
        (false, _) => Vec::new(),
    };
    (dx, dw)
}

/// One thread's share of [`sparse_conv_backward`].
struct OffsetGrads {
    /// The input gradient of the group's offsets.
    dx: Option<Mat>,
    /// `(offset, dW_k)`.
    dw: Vec<(usize, Vec<f32>)>,
}

fn backward_offsets(x: Rows<'_>, gy: Rows<'_>, kernels: Kernels<'_>, map: &KernelMap, offsets: &[usize], want: ConvGrads) -> OffsetGrads {
    let (cin, cout) = (kernels.rows, kernels.cols);
    let mut dx = want.input.then(|| Mat::zeros(map.num_in(), cin));
    let mut dw = Vec::new();
    let (mut gx_rows, mut gy_rows, mut product) = (Vec::new(), Vec::new(), Vec::new());
    for &k in offsets {
        let (ins, outs) = map.pairs(k);
        let n = ins.len();
        if n == 0 {
            continue;
        }
        // The centre offset of a submanifold map reads and writes the rows in place.
        let identity = map.num_in() == map.num_out() && is_identity(ins, outs, map.num_out());
        let g = if identity { gy.data } else { gather_rows(&mut gy_rows, gy, outs) };
        if want.kernel {
            let xk = if identity { x.data } else { gather_rows(&mut gx_rows, x, ins) };
            let mut dw_k = vec![0.0f32; cin * cout];
            gemm_at_b(&mut dw_k, xk, g, n, cin, cout, Parallelism::None);
            dw.push((k, dw_k));
        }
        let Some(dx) = dx.as_mut() else { continue };
        if identity {
            gemm_a_bt(&mut dx.data, g, kernels.get(k), n, cout, cin, true, Parallelism::None);
            continue;
        }
        product.resize(n * cin, 0.0);
        gemm_a_bt(&mut product, g, kernels.get(k), n, cout, cin, false, Parallelism::None);
        for (p, &i) in product.chunks(cin).zip(ins) {
            for (d, v) in dx.row_mut(i as usize).iter_mut().zip(p) {
                *d += v;
            }
        }
    }
    OffsetGrads { dx, dw }
}

/// Rows `rows` of `src`, in order, in `buf` (reused between offsets, not zeroed first).
fn gather_rows<'a>(buf: &'a mut Vec<f32>, src: Rows<'_>, rows: &[u32]) -> &'a [f32] {
    buf.clear();
    buf.reserve(rows.len() * src.cols);
    for &r in rows {
        buf.extend_from_slice(src.row(r as usize));
    }
    buf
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
