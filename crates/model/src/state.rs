//! Named parameter tensors in GSNet's state-dict naming and PyTorch/MinkowskiEngine shapes:
//! the one exchange format between the trainable burn modules, the fast inference path and
//! checkpoint files.
//!
//! Shapes are the PyTorch ones (SPEC §3): sparse kernels `[K³, in, out]` (`[in, out]` for 1×1),
//! sparse biases `[1, out]`, 1D convolutions `[out, in, 1]`, 2D `[out, in, 1, 1]`, batch norm
//! vectors `[C]`. A lookup accepts a stored tensor whose shape differs only by singleton axes,
//! since converters often squeeze them.

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sha2::{Digest, Sha256};

use crate::error::{ModelError, Result};

/// A dense f32 tensor, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

impl ParamTensor {
    pub fn new(shape: Vec<usize>, data: Vec<f32>) -> Result<Self> {
        let n: usize = shape.iter().product();
        if n != data.len() {
            return Err(ModelError::Checkpoint(format!("tensor of shape {shape:?} needs {n} values, got {}", data.len())));
        }
        Ok(Self { shape, data })
    }

    pub fn num_elements(&self) -> usize {
        self.data.len()
    }
}

fn squeezed(shape: &[usize]) -> Vec<usize> {
    shape.iter().copied().filter(|&d| d != 1).collect()
}

/// Whether two shapes agree up to singleton axes.
pub fn shapes_compatible(a: &[usize], b: &[usize]) -> bool {
    squeezed(a) == squeezed(b)
}

/// Names of batch-norm buffers: state, not learned parameters (PyTorch's `parameters()`
/// excludes them, and so does [`StateDict::num_parameters`]).
pub fn is_buffer(name: &str) -> bool {
    name.ends_with(".running_mean") || name.ends_with(".running_var") || name.ends_with(".num_batches_tracked")
}

/// Ordered map of parameter name → tensor.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StateDict {
    tensors: BTreeMap<String, ParamTensor>,
}

impl StateDict {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn insert(&mut self, name: impl Into<String>, tensor: ParamTensor) {
        self.tensors.insert(name.into(), tensor);
    }

    pub fn get(&self, name: &str) -> Option<&ParamTensor> {
        self.tensors.get(name)
    }

    pub fn remove(&mut self, name: &str) -> Option<ParamTensor> {
        self.tensors.remove(name)
    }

    pub fn iter(&self) -> impl Iterator<Item = (&String, &ParamTensor)> {
        self.tensors.iter()
    }

    pub fn len(&self) -> usize {
        self.tensors.len()
    }

    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }

    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }

    /// Learned parameters (batch-norm running statistics excluded).
    pub fn num_parameters(&self) -> usize {
        self.tensors.iter().filter(|(n, _)| !is_buffer(n)).map(|(_, t)| t.num_elements()).sum()
    }

    /// Learned parameters under a name prefix (e.g. `backbone.block1`).
    pub fn num_parameters_under(&self, prefix: &str) -> usize {
        self.tensors
            .iter()
            .filter(|(n, _)| !is_buffer(n) && (n.as_str() == prefix || n.starts_with(&format!("{prefix}."))))
            .map(|(_, t)| t.num_elements())
            .sum()
    }

    /// Tensor `name`, checked against the expected shape (up to singleton axes), with the
    /// data in row-major order of `expected`.
    pub fn fetch(&self, name: &str, expected: &[usize]) -> Result<&[f32]> {
        let t = self.tensors.get(name).ok_or_else(|| ModelError::MissingParameter(name.to_string()))?;
        if !shapes_compatible(&t.shape, expected) {
            return Err(ModelError::ShapeMismatch { name: name.to_string(), expected: expected.to_vec(), found: t.shape.clone() });
        }
        Ok(&t.data)
    }

    /// SHA-256 over names, shapes and little-endian f32 values, in name order: identifies
    /// the weights independently of the file container.
    pub fn sha256(&self) -> String {
        let mut h = Sha256::new();
        for (name, t) in &self.tensors {
            h.update((name.len() as u64).to_le_bytes());
            h.update(name.as_bytes());
            h.update((t.shape.len() as u64).to_le_bytes());
            for &d in &t.shape {
                h.update((d as u64).to_le_bytes());
            }
            for &v in &t.data {
                h.update(v.to_le_bytes());
            }
        }
        hex(&h.finalize())
    }
}

/// Lower-case hex of a byte string.
pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// How a freshly initialised parameter is drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Init {
    /// Uniform in ±sqrt(6 / fan_in) (He/Kaiming for ReLU networks; MinkowskiEngine kernels).
    KaimingUniform {
        fan_in: usize,
    },
    /// Uniform in ±1/sqrt(fan_in) (PyTorch's default for Conv1d/Conv2d weights and biases).
    TorchDefault {
        fan_in: usize,
    },
    Zeros,
    Ones,
}

/// Where modules get their parameters: a seeded random initialisation or a state dict.
pub enum ParamSource<'a> {
    Random(Box<ChaCha8Rng>),
    State(&'a StateDict),
}

impl<'a> ParamSource<'a> {
    /// Deterministic random initialisation.
    pub fn random(seed: u64) -> Self {
        ParamSource::Random(Box::new(ChaCha8Rng::seed_from_u64(seed)))
    }

    pub fn state(state: &'a StateDict) -> Self {
        ParamSource::State(state)
    }

    /// Values of parameter `name` with shape `shape`, row-major.
    pub fn take(&mut self, name: &str, shape: &[usize], init: Init) -> Result<Vec<f32>> {
        let n: usize = shape.iter().product();
        match self {
            ParamSource::State(s) => Ok(s.fetch(name, shape)?.to_vec()),
            ParamSource::Random(rng) => Ok(match init {
                Init::Zeros => vec![0.0; n],
                Init::Ones => vec![1.0; n],
                Init::KaimingUniform { fan_in } => {
                    let b = (6.0 / fan_in.max(1) as f32).sqrt();
                    (0..n).map(|_| rng.random_range(-b..b)).collect()
                }
                Init::TorchDefault { fan_in } => {
                    let b = 1.0 / (fan_in.max(1) as f32).sqrt();
                    (0..n).map(|_| rng.random_range(-b..b)).collect()
                }
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fetch_accepts_singleton_axes_and_rejects_others() {
        let mut s = StateDict::new();
        s.insert("a.weight", ParamTensor::new(vec![4, 3, 1], vec![0.5; 12]).unwrap());
        assert_eq!(s.fetch("a.weight", &[4, 3]).unwrap().len(), 12);
        assert!(matches!(s.fetch("a.weight", &[3, 4]), Err(ModelError::ShapeMismatch { .. })));
        assert!(matches!(s.fetch("b", &[1]), Err(ModelError::MissingParameter(_))));
    }

    #[test]
    fn counts_exclude_buffers_and_hash_is_stable() {
        let mut s = StateDict::new();
        s.insert("x.bn.weight", ParamTensor::new(vec![2], vec![1.0, 2.0]).unwrap());
        s.insert("x.bn.running_mean", ParamTensor::new(vec![2], vec![0.0, 0.0]).unwrap());
        assert_eq!(s.num_parameters(), 2);
        assert_eq!(s.num_parameters_under("x"), 2);
        assert_eq!(s.num_parameters_under("x.b"), 0);
        let h = s.sha256();
        assert_eq!(h.len(), 64);
        let mut t = s.clone();
        t.insert("x.bn.weight", ParamTensor::new(vec![2], vec![1.0, 2.5]).unwrap());
        assert_ne!(t.sha256(), h);
        assert_eq!(s.clone().sha256(), h);
    }

    #[test]
    fn random_source_is_deterministic_and_bounded() {
        let a = ParamSource::random(7).take("w", &[10, 10], Init::KaimingUniform { fan_in: 6 }).unwrap();
        let b = ParamSource::random(7).take("w", &[10, 10], Init::KaimingUniform { fan_in: 6 }).unwrap();
        assert_eq!(a, b);
        assert!(a.iter().all(|v| v.abs() <= 1.0));
    }
}
