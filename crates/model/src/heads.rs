//! Per-point heads on the backbone features (SPEC §3): the MultiGrasp map predictor
//! (objectness logits, parallel and vacuum graspness logits) and the gripper selector.
//!
//! Both are 1×1 convolutions. The map predictor keeps GSNet's name `graspable.conv_graspable`
//! with one extra output row for vacuum graspness: rows `[bg, obj, r_p, r_v]`, so the first
//! three rows are exactly GSNet's `[objectness(2), graspness]`.

use burn::module::Module;
use burn::tensor::{Device, Tensor};

use crate::config::SELECTOR_CLASSES;
use crate::error::Result;
use crate::sparse::Pointwise;
use crate::state::{ParamSource, StateDict};

/// Name of the map predictor's convolution.
pub const GRASPABLE_CONV: &str = "graspable.conv_graspable";
/// Name of the selector's convolution.
pub const SELECTOR_CONV: &str = "selector.conv_selector";
/// Output rows of the map predictor.
pub const ROW_OBJECTNESS_BG: usize = 0;
pub const ROW_OBJECTNESS_OBJ: usize = 1;
pub const ROW_PARALLEL_GRASPNESS: usize = 2;
pub const ROW_VACUUM_GRASPNESS: usize = 3;
/// Rows of the map predictor.
pub const GRASPABLE_ROWS: usize = 4;

/// Map predictor and selector.
#[derive(Module, Debug)]
pub struct PointHeads {
    pub graspable: Pointwise,
    pub selector: Pointwise,
}

impl PointHeads {
    pub fn init(feature_dim: usize, src: &mut ParamSource<'_>, device: &Device) -> Result<Self> {
        Ok(Self {
            graspable: Pointwise::init(feature_dim, GRASPABLE_ROWS, true, 1, GRASPABLE_CONV, src, device)?,
            selector: Pointwise::init(feature_dim, SELECTOR_CLASSES, true, 1, SELECTOR_CONV, src, device)?,
        })
    }

    /// Features `[rows, C]` → (map logits `[rows, 4]`, selector logits `[rows, 3]`).
    pub fn forward(&self, x: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        (self.graspable.forward(x.clone()), self.selector.forward(x))
    }

    pub fn export(&self, out: &mut StateDict) -> Result<()> {
        self.graspable.export(GRASPABLE_CONV, out)?;
        self.selector.export(SELECTOR_CONV, out)
    }
}

/// Probabilities from the head logits of one row (shared by both inference paths).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointMaps {
    pub objectness: f32,
    pub parallel_graspness: f32,
    pub vacuum_graspness: f32,
    pub selector: [f32; 3],
}

pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Decodes one row of map logits and selector logits.
pub fn decode_point(graspable: &[f32], selector: &[f32]) -> PointMaps {
    // Two-class softmax = sigmoid of the logit difference.
    let objectness = sigmoid(graspable[ROW_OBJECTNESS_OBJ] - graspable[ROW_OBJECTNESS_BG]);
    let m = selector.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e = [(selector[0] - m).exp(), (selector[1] - m).exp(), (selector[2] - m).exp()];
    let s = e[0] + e[1] + e[2];
    PointMaps {
        objectness,
        parallel_graspness: sigmoid(graspable[ROW_PARALLEL_GRASPNESS]),
        vacuum_graspness: sigmoid(graspable[ROW_VACUUM_GRASPNESS]),
        selector: [e[0] / s, e[1] / s, e[2] / s],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decode_point_probabilities() {
        let m = decode_point(&[0.0, 0.0, 0.0, 100.0], &[1.0, 1.0, 1.0]);
        assert!((m.objectness - 0.5).abs() < 1e-6);
        assert!((m.parallel_graspness - 0.5).abs() < 1e-6);
        assert!((m.vacuum_graspness - 1.0).abs() < 1e-6);
        assert!(m.selector.iter().all(|p| (p - 1.0 / 3.0).abs() < 1e-6));
        let m = decode_point(&[2.0, 0.0, -50.0, 0.0], &[0.0, 1000.0, 0.0]);
        assert!((m.objectness - sigmoid(-2.0)).abs() < 1e-6);
        assert!(m.parallel_graspness < 1e-6);
        assert!((m.selector[1] - 1.0).abs() < 1e-6);
    }
}
