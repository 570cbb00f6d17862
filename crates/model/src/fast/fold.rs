//! Weight loading from a state dict, with the eval batch norm folded into the convolution.

use super::conv::FoldedConv;
use crate::config::BN_EPSILON;
use crate::error::Result;
use crate::state::StateDict;

impl FoldedConv {
    /// Sparse kernel `{name}.kernel` (+ bias `{name}.bias` if `has_bias`), then the BN
    /// `{bn}.bn.*` if given.
    pub(super) fn sparse(
        s: &StateDict,
        name: &str,
        volume: usize,
        cin: usize,
        cout: usize,
        has_bias: bool,
        bn: Option<&str>,
    ) -> Result<Self> {
        let weight = s.fetch(&format!("{name}.kernel"), &[volume, cin, cout])?.to_vec();
        let bias = if has_bias { s.fetch(&format!("{name}.bias"), &[1, cout])?.to_vec() } else { vec![0.0; cout] };
        let conv = Self { volume, cin, cout, weight, bias };
        match bn {
            Some(bn) => conv.fold_bn(s, bn),
            None => Ok(conv),
        }
    }

    /// PyTorch 1×1 conv `{name}.weight` `[out, in, 1…]` (+ `{name}.bias`), then BN.
    pub(super) fn torch(s: &StateDict, name: &str, cin: usize, cout: usize, has_bias: bool, bn: Option<&str>) -> Result<Self> {
        let w = s.fetch(&format!("{name}.weight"), &[cout, cin])?;
        let mut weight = vec![0.0; cin * cout];
        for o in 0..cout {
            for i in 0..cin {
                weight[i * cout + o] = w[o * cin + i];
            }
        }
        let bias = if has_bias { s.fetch(&format!("{name}.bias"), &[cout])?.to_vec() } else { vec![0.0; cout] };
        let conv = Self { volume: 1, cin, cout, weight, bias };
        match bn {
            Some(bn) => conv.fold_bn(s, bn),
            None => Ok(conv),
        }
    }

    fn fold_bn(mut self, s: &StateDict, bn: &str) -> Result<Self> {
        let c = self.cout;
        let g = s.fetch(&format!("{bn}.bn.weight"), &[c])?;
        let b = s.fetch(&format!("{bn}.bn.bias"), &[c])?;
        let m = s.fetch(&format!("{bn}.bn.running_mean"), &[c])?;
        let v = s.fetch(&format!("{bn}.bn.running_var"), &[c])?;
        let scale: Vec<f32> = (0..c).map(|o| g[o] / (v[o] + BN_EPSILON as f32).sqrt()).collect();
        for row in self.weight.chunks_mut(c) {
            for (w, sc) in row.iter_mut().zip(&scale) {
                *w *= sc;
            }
        }
        for o in 0..c {
            self.bias[o] = (self.bias[o] - m[o]) * scale[o] + b[o];
        }
        Ok(self)
    }
}

/// Two dense layers on the same input side by side.
pub(super) fn hstack(a: &FoldedConv, b: &FoldedConv) -> FoldedConv {
    let cout = a.cout + b.cout;
    let mut weight = Vec::with_capacity(a.cin * cout);
    for i in 0..a.cin {
        weight.extend_from_slice(&a.weight[i * a.cout..(i + 1) * a.cout]);
        weight.extend_from_slice(&b.weight[i * b.cout..(i + 1) * b.cout]);
    }
    let mut bias = a.bias.clone();
    bias.extend_from_slice(&b.bias);
    FoldedConv { volume: 1, cin: a.cin, cout, weight, bias }
}
