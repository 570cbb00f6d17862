//! Dense GEMM kernels (the `gemm` crate) and their thread split on the rayon pool.

use gemm::Parallelism;

pub(super) fn parallelism() -> Parallelism {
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

/// Element strides of a matrix operand: (column, row).
type Strides = (isize, isize);

/// Row-major `rows × cols`.
fn row_major(cols: usize) -> Strides {
    (1, cols as isize)
}

/// The transpose of a row-major `cols × rows` matrix, read in place.
fn transposed(rows: usize) -> Strides {
    (rows as isize, 1)
}

/// `dst (m×n) (+)= lhs (m×k) · rhs (k×n)` with the operands read through `lhs_s` / `rhs_s`;
/// `dst` row-major. The caller bounds every access of both operands.
#[allow(clippy::too_many_arguments)]
fn gemm_strided(
    dst: &mut [f32],
    (lhs, lhs_s): (&[f32], Strides),
    (rhs, rhs_s): (&[f32], Strides),
    m: usize,
    k: usize,
    n: usize,
    accumulate: bool,
    par: Parallelism,
) {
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
    // SAFETY: each operand holds m·k (k·n) elements and its strides, row-major or the
    // transpose of a row-major matrix of that size, address only inside it.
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
            lhs_s.0,
            lhs_s.1,
            rhs.as_ptr(),
            rhs_s.0,
            rhs_s.1,
            1.0,
            1.0,
            false,
            false,
            false,
            par,
        )
    }
}

#[allow(clippy::too_many_arguments)]
pub(super) fn gemm_with(dst: &mut [f32], lhs: &[f32], rhs: &[f32], m: usize, k: usize, n: usize, accumulate: bool, par: Parallelism) {
    gemm_strided(dst, (lhs, row_major(k)), (rhs, row_major(n)), m, k, n, accumulate, par)
}

/// `dst (m×n) = aᵀ · b` for `a` (k×m) and `b` (k×n), all row-major: the weight gradient's
/// product of gathered rows, the transpose read through strides.
pub(super) fn gemm_at_b(dst: &mut [f32], a: &[f32], b: &[f32], k: usize, m: usize, n: usize, par: Parallelism) {
    gemm_strided(dst, (a, transposed(m)), (b, row_major(n)), m, k, n, false, par)
}

/// `dst (m×n) (+)= a · bᵀ` for `a` (m×k) and `b` (n×k), all row-major: the input gradient's
/// product with a kernel's transpose, read through strides.
#[allow(clippy::too_many_arguments)]
pub(super) fn gemm_a_bt(dst: &mut [f32], a: &[f32], b: &[f32], m: usize, k: usize, n: usize, accumulate: bool, par: Parallelism) {
    gemm_strided(dst, (a, row_major(k)), (b, transposed(k)), m, k, n, accumulate, par)
}
