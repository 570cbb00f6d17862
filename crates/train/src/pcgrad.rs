//! PCGrad (Yu et al., "Gradient Surgery for Multi-Task Learning") between the parallel and
//! the vacuum task.
//!
//! Applied to the gradient at the shared representation (the backbone's per-voxel
//! features), the form MGDA-UB uses: burn has no `retain_graph`, so per-task gradients of
//! every backbone parameter would cost one forward per task; at the representation the two
//! task gradients come from two cheap head passes, and the surgically combined gradient is
//! then pushed through the backbone in a single backward.

/// What the surgery did on one step.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Surgery {
    /// Cosine similarity of the two task gradients before projection.
    pub cosine: f32,
    /// Whether they conflicted (negative dot product) and were projected.
    pub projected: bool,
}

/// Combines two task gradients `g_a`, `g_b` from their inner products (`dot = g_a·g_b`,
/// `na = |g_a|²`, `nb = |g_b|²`): when they conflict, each is projected onto the normal
/// plane of the other, `g_a ← g_a − (g_a·g_b / |g_b|²) g_b` (both against the originals),
/// and the sum is taken. Returns the coefficients `[c_a, c_b]` of the result
/// `c_a g_a + c_b g_b`.
pub fn combine(dot: f64, na: f64, nb: f64) -> ([f64; 2], Surgery) {
    let denom = (na * nb).sqrt();
    let cosine = if denom > 0.0 { (dot / denom) as f32 } else { 0.0 };
    if dot >= 0.0 || na == 0.0 || nb == 0.0 {
        return ([1.0, 1.0], Surgery { cosine, projected: false });
    }
    ([1.0 - dot / na, 1.0 - dot / nb], Surgery { cosine, projected: true })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `c_a a + c_b b` for 2-vectors.
    fn combined(a: [f64; 2], b: [f64; 2]) -> ([f64; 2], Surgery) {
        let d = |x: [f64; 2], y: [f64; 2]| x[0] * y[0] + x[1] * y[1];
        let ([ca, cb], s) = combine(d(a, b), d(a, a), d(b, b));
        ([ca * a[0] + cb * b[0], ca * a[1] + cb * b[1]], s)
    }

    #[test]
    fn conflicting_gradients_are_projected() {
        // g1 = (1, 0), g2 = (−1, 1): dot −1, |g1|² = 1, |g2|² = 2.
        // g1' = g1 + g2/2 = (0.5, 0.5); g2' = g2 + g1 = (0, 1); sum (0.5, 1.5).
        let (v, s) = combined([1.0, 0.0], [-1.0, 1.0]);
        assert!(s.projected);
        assert!((s.cosine + 1.0 / 2f32.sqrt()).abs() < 1e-6);
        assert!((v[0] - 0.5).abs() < 1e-12 && (v[1] - 1.5).abs() < 1e-12, "{v:?}");
        // Each projected gradient is orthogonal to the other task's original gradient:
        // (0.5, 0.5)·(−1, 1) = 0 and (0, 1)·(1, 0) = 0, so the sum has a non-negative dot with
        // both originals.
        assert!(v[0] * 1.0 + v[1] * 0.0 >= 0.0);
        assert!(-v[0] + v[1] * 1.0 >= 0.0);
    }

    #[test]
    fn agreeing_gradients_are_summed() {
        let (v, s) = combined([1.0, 2.0], [3.0, -1.0]);
        assert!(!s.projected);
        assert_eq!(v, [4.0, 1.0]);
        let (v, s) = combined([0.0, 0.0], [3.0, -1.0]);
        assert!(!s.projected);
        assert_eq!(v, [3.0, -1.0]);
    }
}
