//! Balancing of the task gradients at the shared representation (the backbone's per-voxel
//! features) before PCGrad combines them.
//!
//! With SPEC §4's weights the parallel task (β·BCE with λ = 10, γ·view, the refiner) sends
//! far larger gradients into the backbone than the vacuum task or objectness, and the shared
//! features serve the parallel task first (RESULTS.md: multitask vacuum AP 20+ points below
//! single-task vacuum). `EqualNorm` rescales each source to the mean norm of all sources, so
//! every task moves the backbone equally hard while the total step size stays the same; the
//! heads' own parameter gradients are untouched.

use serde::{Deserialize, Serialize};

/// How the per-task gradients at the features are weighed against each other.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GradientBalance {
    /// As the loss weights make them (SPEC §4).
    #[default]
    Sum,
    /// Each source scaled to the mean L2 norm of the sources.
    EqualNorm,
}

/// The factor each source is multiplied by, from the sources' norms (zero norms keep 1 and
/// do not count towards the mean).
pub fn scales<const N: usize>(balance: GradientBalance, norms: &[f32; N]) -> [f32; N] {
    let live = |n: f32| n > 0.0 && n.is_finite();
    let count = norms.iter().filter(|&&n| live(n)).count();
    match balance {
        GradientBalance::Sum => [1.0; N],
        GradientBalance::EqualNorm if count == 0 => [1.0; N],
        GradientBalance::EqualNorm => {
            let target = norms.iter().filter(|&&n| live(n)).sum::<f32>() / count as f32;
            norms.map(|n| if live(n) { target / n } else { 1.0 })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_norm_keeps_the_total_and_evens_the_sources() {
        // Norms 1, 3, 8 → mean 4 → scales 4, 4/3, 1/2; each scaled source has norm 4.
        let s = scales(GradientBalance::EqualNorm, &[1.0, 3.0, 8.0]);
        for (got, want) in s.iter().zip([4.0, 4.0 / 3.0, 0.5]) {
            assert!((got - want).abs() < 1e-6, "{s:?}");
        }
        let norms: Vec<f32> = [1.0f32, 3.0, 8.0].iter().zip(&s).map(|(n, k)| n * k).collect();
        assert!(norms.iter().all(|n| (n - 4.0).abs() < 1e-5));
        assert!((norms.iter().sum::<f32>() - 12.0).abs() < 1e-5);
    }

    #[test]
    fn zero_sources_and_sum_are_left_alone() {
        assert_eq!(scales(GradientBalance::EqualNorm, &[0.0, 2.0]), [1.0, 1.0]);
        assert_eq!(scales(GradientBalance::EqualNorm, &[0.0, 0.0]), [1.0, 1.0]);
        assert_eq!(scales(GradientBalance::Sum, &[1.0, 9.0]), [1.0, 1.0]);
    }
}
