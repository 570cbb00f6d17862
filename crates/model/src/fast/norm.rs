//! Batch normalisation in training mode over voxel rows `[rows][channels]`, with its
//! gradient: the trainer's fused alternative to burn's composed `batch_norm_train` (which
//! transposes the activations to channel-major and back on every call).
//!
//! Statistics are accumulated in f64 per channel (mean first, then the centred second moment,
//! as burn computes them); the variance is the biased one, which is what burn's running
//! statistics average.

use rayon::prelude::*;

use super::ROWS_PER_TASK;

/// Per-channel batch mean and biased variance of `x` `[rows][c]`.
pub fn row_moments(x: &[f32], c: usize) -> (Vec<f32>, Vec<f32>) {
    let rows = x.len().checked_div(c).unwrap_or(0);
    if rows == 0 {
        return (vec![0.0; c], vec![0.0; c]);
    }
    let sums = column_sums(x, c, |_, v| v as f64);
    let mean: Vec<f32> = sums.iter().map(|s| (s / rows as f64) as f32).collect();
    let squares = column_sums(x, c, |j, v| {
        let d = v as f64 - mean[j] as f64;
        d * d
    });
    let variance = squares.iter().map(|s| (s / rows as f64) as f32).collect();
    (mean, variance)
}

/// `Σ_rows f(channel, x[row][channel])` per channel, over row chunks in parallel.
fn column_sums(x: &[f32], c: usize, f: impl Fn(usize, f32) -> f64 + Sync) -> Vec<f64> {
    let partials: Vec<Vec<f64>> = x
        .par_chunks(ROWS_PER_TASK * c)
        .map(|chunk| {
            let mut acc = vec![0.0f64; c];
            for row in chunk.chunks(c) {
                for (j, (a, &v)) in acc.iter_mut().zip(row).enumerate() {
                    *a += f(j, v);
                }
            }
            acc
        })
        .collect();
    sum_in_order(partials, c)
}

/// The chunks' partial sums added in chunk order: the same result whatever thread ran
/// which chunk (a resumed training run repeats the uninterrupted one bit for bit).
fn sum_in_order(partials: Vec<Vec<f64>>, c: usize) -> Vec<f64> {
    partials.into_iter().fold(vec![0.0f64; c], |mut a, b| {
        a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
        a
    })
}

/// `1 / sqrt(var + ε)` per channel.
pub fn inverse_std(variance: &[f32], epsilon: f64) -> Vec<f32> {
    variance.iter().map(|&v| (1.0 / (v as f64 + epsilon).sqrt()) as f32).collect()
}

/// `y = (x − μ) · γ / σ + β` row by row.
pub fn normalize(x: &[f32], mean: &[f32], inv_std: &[f32], gamma: &[f32], beta: &[f32]) -> Vec<f32> {
    let c = mean.len();
    let scale: Vec<f32> = gamma.iter().zip(inv_std).map(|(g, s)| g * s).collect();
    let mut y = vec![0.0f32; x.len()];
    if c == 0 {
        return y;
    }
    y.par_chunks_mut(ROWS_PER_TASK * c).zip(x.par_chunks(ROWS_PER_TASK * c)).for_each(|(yc, xc)| {
        for (yr, xr) in yc.chunks_mut(c).zip(xc.chunks(c)) {
            for j in 0..c {
                yr[j] = (xr[j] - mean[j]) * scale[j] + beta[j];
            }
        }
    });
    y
}

/// Gradients of [`normalize`] with batch statistics: `(dx, dγ, dβ)` from `dy`, with
/// `x̂ = (x − μ)/σ`: `dβ = Σ dy`, `dγ = Σ dy·x̂`, `dx = γ/σ · (dy − dβ/N − x̂·dγ/N)`.
pub fn normalize_grad(x: &[f32], dy: &[f32], mean: &[f32], inv_std: &[f32], gamma: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let c = mean.len();
    let rows = x.len().checked_div(c).unwrap_or(0);
    if rows == 0 {
        return (vec![0.0; x.len()], vec![0.0; c], vec![0.0; c]);
    }
    let pairs = x.par_chunks(ROWS_PER_TASK * c).zip(dy.par_chunks(ROWS_PER_TASK * c));
    let partials: Vec<(Vec<f64>, Vec<f64>)> = pairs
        .map(|(xc, gc)| {
            let (mut a, mut b) = (vec![0.0f64; c], vec![0.0f64; c]);
            for (xr, gr) in xc.chunks(c).zip(gc.chunks(c)) {
                for j in 0..c {
                    let g = gr[j] as f64;
                    a[j] += g;
                    b[j] += g * ((xr[j] - mean[j]) * inv_std[j]) as f64;
                }
            }
            (a, b)
        })
        .collect();
    let (dy_parts, dy_xhat_parts): (Vec<_>, Vec<_>) = partials.into_iter().unzip();
    let (sum_dy, sum_dy_xhat) = (sum_in_order(dy_parts, c), sum_in_order(dy_xhat_parts, c));
    let n = rows as f64;
    let mean_dy: Vec<f32> = sum_dy.iter().map(|s| (s / n) as f32).collect();
    let mean_dy_xhat: Vec<f32> = sum_dy_xhat.iter().map(|s| (s / n) as f32).collect();
    let scale: Vec<f32> = gamma.iter().zip(inv_std).map(|(g, s)| g * s).collect();
    let mut dx = vec![0.0f32; x.len()];
    dx.par_chunks_mut(ROWS_PER_TASK * c).zip(x.par_chunks(ROWS_PER_TASK * c)).zip(dy.par_chunks(ROWS_PER_TASK * c)).for_each(
        |((dc, xc), gc)| {
            for ((dr, xr), gr) in dc.chunks_mut(c).zip(xc.chunks(c)).zip(gc.chunks(c)) {
                for j in 0..c {
                    let xhat = (xr[j] - mean[j]) * inv_std[j];
                    dr[j] = scale[j] * (gr[j] - mean_dy[j] - xhat * mean_dy_xhat[j]);
                }
            }
        },
    );
    let dgamma = sum_dy_xhat.iter().map(|&s| s as f32).collect();
    let dbeta = sum_dy.iter().map(|&s| s as f32).collect();
    (dx, dgamma, dbeta)
}
