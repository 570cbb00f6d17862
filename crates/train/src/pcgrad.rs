//! PCGrad (Yu et al., "Gradient Surgery for Multi-Task Learning") between the parallel and
//! the vacuum task.
//!
//! Applied to the gradient at the shared representation (the backbone's per-voxel
//! features), the form MGDA-UB uses: burn has no `retain_graph`, so per-task gradients of
//! every backbone parameter would cost one forward per task; at the representation the two
//! task gradients come from two cheap head passes, and the surgically combined gradient is
//! then pushed through the backbone in a single backward.

use burn::tensor::Tensor;

use crate::loss::scalar;

/// What the surgery did on one step.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Surgery {
    /// Cosine similarity of the two task gradients before projection.
    pub cosine: f32,
    /// Whether they conflicted (negative dot product) and were projected.
    pub projected: bool,
}

/// Combines two task gradients: when they conflict, each is projected onto the normal plane
/// of the other, `g_a ← g_a − (g_a·g_b / |g_b|²) g_b` (both against the originals), and the
/// sum is returned.
pub fn combine(a: Tensor<2>, b: Tensor<2>) -> (Tensor<2>, Surgery) {
    let dot = scalar((a.clone() * b.clone()).sum());
    let na = scalar(a.clone().powf_scalar(2.0).sum());
    let nb = scalar(b.clone().powf_scalar(2.0).sum());
    let denom = (na * nb).sqrt();
    let cosine = if denom > 0.0 { dot / denom } else { 0.0 };
    if dot >= 0.0 || na == 0.0 || nb == 0.0 {
        return (a + b, Surgery { cosine, projected: false });
    }
    let a_proj = a.clone() - b.clone() * (dot / nb);
    let b_proj = b - a * (dot / na);
    (a_proj + b_proj, Surgery { cosine, projected: true })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loss::matrix;
    use burn::tensor::Device;

    fn values(t: Tensor<2>) -> Vec<f32> {
        t.into_data().try_into_vec::<f32>().unwrap()
    }

    #[test]
    fn conflicting_gradients_are_projected() {
        let d = Device::flex();
        // g1 = (1, 0), g2 = (−1, 1): dot −1, |g1|² = 1, |g2|² = 2.
        // g1' = g1 + g2/2 = (0.5, 0.5); g2' = g2 + g1 = (0, 1); sum (0.5, 1.5).
        let (g, s) = combine(matrix(vec![1.0, 0.0], 1, 2, &d), matrix(vec![-1.0, 1.0], 1, 2, &d));
        assert!(s.projected);
        assert!((s.cosine + 1.0 / 2f32.sqrt()).abs() < 1e-6);
        let v = values(g);
        assert!((v[0] - 0.5).abs() < 1e-6 && (v[1] - 1.5).abs() < 1e-6, "{v:?}");
        // Each projected gradient is orthogonal to the other task's original gradient:
        // (0.5, 0.5)·(−1, 1) = 0 and (0, 1)·(1, 0) = 0, so the sum has a non-negative dot with
        // both originals.
        assert!(v[0] * 1.0 + v[1] * 0.0 >= 0.0);
        assert!(-v[0] + v[1] * 1.0 >= 0.0);
    }

    #[test]
    fn agreeing_gradients_are_summed() {
        let d = Device::flex();
        let (g, s) = combine(matrix(vec![1.0, 2.0], 1, 2, &d), matrix(vec![3.0, -1.0], 1, 2, &d));
        assert!(!s.projected);
        assert_eq!(values(g), vec![4.0, 1.0]);
        let (g, s) = combine(matrix(vec![0.0, 0.0], 1, 2, &d), matrix(vec![3.0, -1.0], 1, 2, &d));
        assert!(!s.projected);
        assert_eq!(values(g), vec![3.0, -1.0]);
    }
}
