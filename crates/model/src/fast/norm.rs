//! Batch normalisation in training mode over voxel rows `[rows][channels]`, with its
//! gradient: the trainer's fused alternative to burn's composed `batch_norm_train` (which
//! transposes the activations to channel-major and back on every call).
//!
//! Statistics are accumulated per channel in f32 within chunks of rows and in f64 across
//! them (mean first, then the centred second moment, as burn computes them); the variance is
//! the biased one, which is what burn's running statistics average.

use rayon::prelude::*;

use super::ROWS_PER_TASK;

/// Elements per rayon task of a pass that does not need rows (256 rows of 64 channels).
const ELEMENTS_PER_TASK: usize = ROWS_PER_TASK * 64;

/// Per-channel batch mean and biased variance of `x` `[rows][c]`.
pub fn row_moments(x: &[f32], c: usize) -> (Vec<f32>, Vec<f32>) {
    let rows = x.len().checked_div(c).unwrap_or(0);
    if rows == 0 {
        return (vec![0.0; c], vec![0.0; c]);
    }
    let sums = column_sums(x, c, |acc, row| acc.iter_mut().zip(row).for_each(|(a, &v)| *a += v));
    let mean: Vec<f32> = sums.iter().map(|s| (s / rows as f64) as f32).collect();
    let squares = column_sums(x, c, |acc, row| {
        acc.iter_mut().zip(row).zip(&mean).for_each(|((a, &v), &m)| {
            let d = v - m;
            *a += d * d;
        })
    });
    let variance = squares.iter().map(|s| (s / rows as f64) as f32).collect();
    (mean, variance)
}

/// Per-channel sums of `add(acc, row)` over the rows: f32 within a chunk of
/// [`ROWS_PER_TASK`] rows (the inner loop vectorises), f64 across chunks, in chunk order.
fn column_sums(x: &[f32], c: usize, add: impl Fn(&mut [f32], &[f32]) + Sync) -> Vec<f64> {
    let partials: Vec<Vec<f32>> = x
        .par_chunks(ROWS_PER_TASK * c)
        .map(|chunk| {
            let mut acc = vec![0.0f32; c];
            chunk.chunks_exact(c).for_each(|row| add(&mut acc, row));
            acc
        })
        .collect();
    sum_in_order(partials, c)
}

/// The chunks' partial sums added in chunk order: the same result whatever thread ran
/// which chunk (a resumed training run repeats the uninterrupted one bit for bit).
fn sum_in_order(partials: Vec<Vec<f32>>, c: usize) -> Vec<f64> {
    partials.into_iter().fold(vec![0.0f64; c], |mut a, b| {
        a.iter_mut().zip(b).for_each(|(x, y)| *x += y as f64);
        a
    })
}

/// `1 / sqrt(var + ε)` per channel.
pub fn inverse_std(variance: &[f32], epsilon: f64) -> Vec<f32> {
    variance.iter().map(|&v| (1.0 / (v as f64 + epsilon).sqrt()) as f32).collect()
}

/// `y = (x − μ) · γ / σ + β` row by row.
pub fn normalize(x: &[f32], mean: &[f32], inv_std: &[f32], gamma: &[f32], beta: &[f32]) -> Vec<f32> {
    affine_rows(x, mean, inv_std, gamma, beta, None, false)
}

/// `y = max(0, (x − μ) · γ / σ + β [+ r])` row by row: [`normalize`] with the ReLU (and the
/// residual `r` of a block's end) in the same pass.
pub fn normalize_relu(x: &[f32], mean: &[f32], inv_std: &[f32], gamma: &[f32], beta: &[f32], residual: Option<&[f32]>) -> Vec<f32> {
    affine_rows(x, mean, inv_std, gamma, beta, residual, true)
}

/// The normalisation's affine map per row, then `+ residual` and the ReLU where asked.
fn affine_rows(x: &[f32], mean: &[f32], inv_std: &[f32], gamma: &[f32], beta: &[f32], residual: Option<&[f32]>, relu: bool) -> Vec<f32> {
    let c = mean.len();
    let scale: Vec<f32> = gamma.iter().zip(inv_std).map(|(g, s)| g * s).collect();
    let mut y = vec![0.0f32; x.len()];
    if c == 0 {
        return y;
    }
    let chunk = ROWS_PER_TASK * c;
    y.par_chunks_mut(chunk).zip(x.par_chunks(chunk)).enumerate().for_each(|(i, (yc, xc))| {
        let rc = residual.map(|r| &r[i * chunk..i * chunk + xc.len()]);
        for (row, (yr, xr)) in yc.chunks_exact_mut(c).zip(xc.chunks_exact(c)).enumerate() {
            for ((((y, &x), &m), &k), &b) in yr.iter_mut().zip(xr).zip(mean).zip(&scale).zip(beta) {
                *y = (x - m) * k + b;
            }
            if let Some(rc) = rc {
                yr.iter_mut().zip(&rc[row * c..(row + 1) * c]).for_each(|(y, &r)| *y += r);
            }
            if relu {
                yr.iter_mut().for_each(|y| *y = y.max(0.0));
            }
        }
    });
    y
}

/// `dy` where the ReLU's output `y` is positive, 0 elsewhere: the gradient at the ReLU's input.
pub fn relu_grad(y: &[f32], dy: &[f32]) -> Vec<f32> {
    let mut g = vec![0.0f32; dy.len()];
    let chunk = ELEMENTS_PER_TASK;
    g.par_chunks_mut(chunk).zip(y.par_chunks(chunk).zip(dy.par_chunks(chunk))).for_each(|(g, (y, dy))| {
        for ((g, &y), &d) in g.iter_mut().zip(y).zip(dy) {
            *g = if y > 0.0 { d } else { 0.0 };
        }
    });
    g
}

/// Gradients of [`normalize`] with batch statistics: `(dx, dγ, dβ)` from `dy`, with
/// `x̂ = (x − μ)/σ`: `dβ = Σ dy`, `dγ = Σ dy·x̂`, `dx = γ/σ · (dy − dβ/N − x̂·dγ/N)`.
pub fn normalize_grad(x: &[f32], dy: &[f32], mean: &[f32], inv_std: &[f32], gamma: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    grad_rows(x, dy, dy, |d, _| d, mean, inv_std, gamma)
}

/// [`normalize_grad`] of [`normalize_relu`] without a residual, from the ReLU's output `y`
/// and its gradient `dy`: the ReLU's mask applied as the rows are read, not as a pass of its
/// own.
pub fn normalize_relu_grad(
    x: &[f32],
    y: &[f32],
    dy: &[f32],
    mean: &[f32],
    inv_std: &[f32],
    gamma: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    grad_rows(x, dy, y, |d, y| if y > 0.0 { d } else { 0.0 }, mean, inv_std, gamma)
}

/// [`normalize_grad`] with the output gradient `grad(dy, at)` per element.
#[allow(clippy::too_many_arguments)]
fn grad_rows(
    x: &[f32],
    dy: &[f32],
    at: &[f32],
    grad: impl Fn(f32, f32) -> f32 + Sync,
    mean: &[f32],
    inv_std: &[f32],
    gamma: &[f32],
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let c = mean.len();
    let rows = x.len().checked_div(c).unwrap_or(0);
    if rows == 0 {
        return (vec![0.0; x.len()], vec![0.0; c], vec![0.0; c]);
    }
    let chunk = ROWS_PER_TASK * c;
    let partials: Vec<(Vec<f32>, Vec<f32>)> = x
        .par_chunks(chunk)
        .zip(dy.par_chunks(chunk).zip(at.par_chunks(chunk)))
        .map(|(xc, (gc, ac))| {
            let (mut a, mut b) = (vec![0.0f32; c], vec![0.0f32; c]);
            for ((xr, gr), ar) in xc.chunks_exact(c).zip(gc.chunks_exact(c)).zip(ac.chunks_exact(c)) {
                let per_channel = mean.iter().zip(inv_std);
                for ((((a, b), (&x, (&m, &s))), &g), &at) in a.iter_mut().zip(b.iter_mut()).zip(xr.iter().zip(per_channel)).zip(gr).zip(ar)
                {
                    let g = grad(g, at);
                    *a += g;
                    *b += g * ((x - m) * s);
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
    dx.par_chunks_mut(chunk).zip(x.par_chunks(chunk)).zip(dy.par_chunks(chunk).zip(at.par_chunks(chunk))).for_each(
        |((dc, xc), (gc, ac))| {
            for (((dr, xr), gr), ar) in dc.chunks_exact_mut(c).zip(xc.chunks_exact(c)).zip(gc.chunks_exact(c)).zip(ac.chunks_exact(c)) {
                let per_channel = mean.iter().zip(inv_std).zip(&scale).zip(&mean_dy).zip(&mean_dy_xhat);
                for ((((d, &x), &g), &at), ((((&m, &s), &k), &mdy), &mdx)) in dr.iter_mut().zip(xr).zip(gr).zip(ar).zip(per_channel) {
                    *d = k * (grad(g, at) - mdy - (x - m) * s * mdx);
                }
            }
        },
    );
    let dgamma = sum_dy_xhat.iter().map(|&s| s as f32).collect();
    let dbeta = sum_dy.iter().map(|&s| s as f32).collect();
    (dx, dgamma, dbeta)
}
