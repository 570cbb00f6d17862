//! Elementwise and column helpers on [`Mat`]: residual add, ReLU, concatenation, column split.

use rayon::prelude::*;

use super::ROWS_PER_TASK;
use crate::mat::Mat;

pub(super) fn add_inplace(m: &mut Mat, other: &Mat) {
    let w = ROWS_PER_TASK * m.cols.max(1);
    m.data.par_chunks_mut(w).zip(other.data.par_chunks(w)).for_each(|(a, b)| {
        for (x, y) in a.iter_mut().zip(b) {
            *x += y;
        }
    });
}

pub(super) fn relu_inplace(m: &mut Mat) {
    m.data.par_chunks_mut(ROWS_PER_TASK * m.cols.max(1)).for_each(|c| {
        for v in c {
            *v = v.max(0.0);
        }
    });
}

pub(super) fn add_relu_inplace(m: &mut Mat, other: &Mat) {
    let w = ROWS_PER_TASK * m.cols.max(1);
    m.data.par_chunks_mut(w).zip(other.data.par_chunks(w)).for_each(|(a, b)| {
        for (x, y) in a.iter_mut().zip(b) {
            *x = (*x + y).max(0.0);
        }
    });
}

/// Channel concatenation `[a | b]`.
pub(super) fn concat(a: &Mat, b: &Mat) -> Mat {
    debug_assert_eq!(a.rows, b.rows);
    let c = a.cols + b.cols;
    let mut out = Mat::zeros(a.rows, c);
    out.data.par_chunks_mut(c).enumerate().for_each(|(r, row)| {
        row[..a.cols].copy_from_slice(a.row(r));
        row[a.cols..].copy_from_slice(b.row(r));
    });
    out
}

pub(super) fn split_cols(m: &Mat, at: usize) -> (Mat, Mat) {
    let mut a = Vec::with_capacity(m.rows * at);
    let mut b = Vec::with_capacity(m.rows * (m.cols - at));
    for r in 0..m.rows {
        let row = m.row(r);
        a.extend_from_slice(&row[..at]);
        b.extend_from_slice(&row[at..]);
    }
    (Mat::from_vec(m.rows, at, a), Mat::from_vec(m.rows, m.cols - at, b))
}
