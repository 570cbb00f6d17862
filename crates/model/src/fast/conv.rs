//! Folded convolutions on plain buffers: the sparse gather → GEMM → scatter-add forward, its
//! thread strategies, and the dense 1×1 forward.

use gemm::Parallelism;
use multigrasp_geometry::kernel_map::KernelMap;
use rayon::prelude::*;

use super::ROWS_PER_TASK;
use super::gemm::{gemm_into, gemm_with, parallelism};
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
