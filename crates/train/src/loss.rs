//! The loss functions of SPEC §4 on burn tensors (differentiable in the predictions).
//! Each returns a scalar (`[1]`) tensor; reductions are means over the rows that count.

use burn::tensor::activation::{log_softmax, relu};
use burn::tensor::{Device, Int, Tensor, TensorData};

/// Smooth L1 (Huber with β = 1, PyTorch's default) per element.
pub fn smooth_l1_elements<const D: usize>(pred: Tensor<D>, target: Tensor<D>) -> Tensor<D> {
    let d = (pred - target).abs();
    let small = d.clone().lower_elem(1.0);
    let quadratic = d.clone().powf_scalar(2.0) * 0.5;
    let linear = d - 0.5;
    linear.mask_where(small, quadratic)
}

/// Mean Smooth L1 over all elements.
pub fn smooth_l1<const D: usize>(pred: Tensor<D>, target: Tensor<D>) -> Tensor<1> {
    smooth_l1_elements(pred, target).mean()
}

/// Mean Smooth L1 over the elements where `mask` is 1 (0 when none is).
pub fn masked_smooth_l1<const D: usize>(pred: Tensor<D>, target: Tensor<D>, mask: Tensor<D>) -> Tensor<1> {
    let count = mask.clone().sum();
    let total = (smooth_l1_elements(pred, target) * mask).sum();
    total / count.clamp_min(1.0)
}

/// `log(1 + exp(x))` without overflow.
fn softplus(x: Tensor<2>) -> Tensor<2> {
    relu(x.clone()) + x.abs().neg().exp().log1p()
}

/// Weighted binary cross-entropy on logits with soft targets, averaged over the rows with
/// `mask` 1: `−[λ·y·log σ(z) + (1 − y)·log(1 − σ(z))]` (SPEC §4: λ = 10 parallel, 1 vacuum).
/// `logits`, `target`, `mask`: `[N, 1]`.
pub fn weighted_bce_with_logits(logits: Tensor<2>, target: Tensor<2>, mask: Tensor<2>, positive_weight: f32) -> Tensor<1> {
    let pos = softplus(logits.clone().neg()) * target.clone() * positive_weight;
    let neg = softplus(logits) * (target.neg() + 1.0);
    let count = mask.clone().sum();
    ((pos + neg) * mask).sum() / count.clamp_min(1.0)
}

/// Mean cross-entropy of `[N, K]` logits against class indices.
pub fn cross_entropy(logits: Tensor<2>, classes: &[u8], device: &Device) -> Tensor<1> {
    let [n, k] = logits.dims();
    let onehot = one_hot(classes, k, device);
    let logp = log_softmax(logits, 1);
    (logp * onehot).sum().neg() / n.max(1) as f32
}

/// Cross-entropy of `[N, K]` logits against a target distribution per row: each row of
/// `weights` (non-negative) is normalised to sum 1, rows without weight are skipped, and the
/// loss is the mean over the remaining rows of `−Σ_k p_k log softmax(z)_k`.
pub fn soft_cross_entropy(logits: Tensor<2>, weights: &[f32], device: &Device) -> Tensor<1> {
    let [n, k] = logits.dims();
    let mut target = weights.to_vec();
    let mut rows = 0usize;
    for row in target.chunks_mut(k.max(1)) {
        let total: f32 = row.iter().map(|&w| w.max(0.0)).sum();
        if total > 0.0 {
            row.iter_mut().for_each(|w| *w = w.max(0.0) / total);
            rows += 1;
        } else {
            row.iter_mut().for_each(|w| *w = 0.0);
        }
    }
    let logp = log_softmax(logits, 1);
    (logp * matrix(target, n, k, device)).sum().neg() / rows.max(1) as f32
}

/// Cross-entropy of `[N, K]` logits with a weight per class: `Σ w_{c_i}·(−log p_i) / Σ w_{c_i}`
/// (0 for an empty batch).
pub fn weighted_cross_entropy(logits: Tensor<2>, classes: &[u8], class_weights: &[f32], device: &Device) -> Tensor<1> {
    let [n, k] = logits.dims();
    let weight = |c: u8| class_weights.get(c as usize).copied().unwrap_or(0.0);
    let row_weights: Vec<f32> = classes.iter().map(|&c| weight(c)).collect();
    let total: f32 = row_weights.iter().sum();
    let onehot = one_hot(classes, k, device) * matrix(row_weights, n, 1, device);
    let logp = log_softmax(logits, 1);
    (logp * onehot).sum().neg() / total.max(f32::MIN_POSITIVE)
}

/// Weights that make every class present in `classes` count equally (1 / its count; 0 for
/// absent classes), so a rare class is not drowned by a common one.
pub fn balanced_class_weights(classes: &[u8], k: usize) -> Vec<f32> {
    let mut counts = vec![0usize; k];
    for &c in classes {
        if let Some(n) = counts.get_mut(c as usize) {
            *n += 1;
        }
    }
    counts.iter().map(|&n| if n > 0 { 1.0 / n as f32 } else { 0.0 }).collect()
}

/// `[N, K]` one-hot float matrix.
pub fn one_hot(classes: &[u8], k: usize, device: &Device) -> Tensor<2> {
    let n = classes.len();
    let mut data = vec![0.0f32; n * k];
    for (i, &c) in classes.iter().enumerate() {
        if (c as usize) < k {
            data[i * k + c as usize] = 1.0;
        }
    }
    Tensor::from_data(TensorData::new(data, [n, k]), device)
}

/// A `[N, 1]` column.
pub fn column(values: &[f32], device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values.to_vec(), [values.len(), 1]), device)
}

/// A `[rows, cols]` matrix.
pub fn matrix(values: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values, [rows, cols]), device)
}

/// A 1-D index tensor.
pub fn index(idx: &[u32], device: &Device) -> Tensor<1, Int> {
    let v: Vec<i64> = idx.iter().map(|&i| i64::from(i)).collect();
    let n = v.len();
    Tensor::from_data(TensorData::new(v, [n]), device)
}

/// The value of a scalar tensor.
pub fn scalar(t: Tensor<1>) -> f32 {
    t.into_data().try_into_vec::<f32>().ok().and_then(|v| v.first().copied()).unwrap_or(f32::NAN)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dev() -> Device {
        Device::flex()
    }

    #[test]
    fn smooth_l1_hand_computed() {
        let d = dev();
        let p = matrix(vec![0.0, 0.5, 3.0, -2.0], 2, 2, &d);
        let t = matrix(vec![0.0, 0.0, 0.0, 0.0], 2, 2, &d);
        // 0, 0.125, 2.5, 1.5 → mean 1.03125
        assert!((scalar(smooth_l1(p.clone(), t.clone())) - 1.03125).abs() < 1e-6);
        let m = matrix(vec![0.0, 1.0, 1.0, 0.0], 2, 2, &d);
        assert!((scalar(masked_smooth_l1(p, t, m)) - (0.125 + 2.5) / 2.0).abs() < 1e-6);
    }

    #[test]
    fn weighted_bce_hand_computed() {
        let d = dev();
        // z = 0: log σ = log(1 − σ) = −ln 2.  y = 1, λ = 10 → 10 ln 2; y = 0 → ln 2;
        // y = 0.5 → (5 + 0.5) ln 2; masked row ignored.
        let z = column(&[0.0, 0.0, 0.0, 100.0], &d);
        let y = column(&[1.0, 0.0, 0.5, 0.0], &d);
        let m = column(&[1.0, 1.0, 1.0, 0.0], &d);
        let l = scalar(weighted_bce_with_logits(z, y, m, 10.0));
        let ln2 = std::f32::consts::LN_2;
        assert!((l - (10.0 + 1.0 + 5.5) * ln2 / 3.0).abs() < 1e-5, "{l}");
        // Large logits stay finite.
        let z = column(&[80.0, -80.0], &d);
        let y = column(&[1.0, 0.0], &d);
        let m = column(&[1.0, 1.0], &d);
        let l = scalar(weighted_bce_with_logits(z, y, m, 1.0));
        assert!(l.is_finite() && l < 1e-6, "{l}");
    }

    #[test]
    fn cross_entropy_hand_computed() {
        let d = dev();
        let logits = matrix(vec![0.0, 0.0, 0.0, 2.0, 0.0, 0.0], 2, 3, &d);
        let l = scalar(cross_entropy(logits, &[0, 0], &d));
        let e2 = 2f32.exp();
        let expect = (3f32.ln() + -(e2 / (e2 + 2.0)).ln()) / 2.0;
        assert!((l - expect).abs() < 1e-5, "{l} vs {expect}");
    }

    #[test]
    fn soft_cross_entropy_hand_computed() {
        let d = dev();
        // Row 0: logits (0, ln 3) against (1, 1)/2 → −(ln ¼ + ln ¾)/2; row 1 has no target.
        let l3 = 3f32.ln();
        let logits = matrix(vec![0.0, l3, 5.0, -5.0], 2, 2, &d);
        let l = scalar(soft_cross_entropy(logits.clone(), &[2.0, 2.0, 0.0, 0.0], &d));
        let expect = -(0.25f32.ln() + 0.75f32.ln()) / 2.0;
        assert!((l - expect).abs() < 1e-5, "{l} vs {expect}");
        // A one-hot target is the plain cross-entropy.
        let one = scalar(soft_cross_entropy(logits.clone().narrow(0, 0, 1), &[0.0, 1.0], &d));
        let plain = scalar(cross_entropy(logits.narrow(0, 0, 1), &[1], &d));
        assert!((one - plain).abs() < 1e-6);
    }

    #[test]
    fn weighted_cross_entropy_hand_computed() {
        let d = dev();
        // Rows: class 0 with logits (0, 0) → ln 2; class 1 twice with (0, ln 3) → ln(4/3).
        let l3 = 3f32.ln();
        let logits = matrix(vec![0.0, 0.0, 0.0, l3, 0.0, l3], 3, 2, &d);
        let classes = [0u8, 1, 1];
        let w = balanced_class_weights(&classes, 2);
        assert_eq!(w, vec![1.0, 0.5]);
        // Balanced: each class's mean counts once → (ln 2 + ln 4/3) / 2.
        let l = scalar(weighted_cross_entropy(logits.clone(), &classes, &w, &d));
        let expect = (2f32.ln() + (4.0f32 / 3.0).ln()) / 2.0;
        assert!((l - expect).abs() < 1e-5, "{l} vs {expect}");
        // Unit weights are the plain mean.
        let plain = scalar(cross_entropy(logits.clone(), &classes, &d));
        let unit = scalar(weighted_cross_entropy(logits, &classes, &[1.0, 1.0], &d));
        assert!((plain - unit).abs() < 1e-6);
        // Absent classes get no weight.
        assert_eq!(balanced_class_weights(&[2, 2], 3), vec![0.0, 0.0, 0.5]);
    }
}
