//! The sparse convolution as one burn operation with a hand-written backward, on the fast
//! path's kernels ([`crate::fast`]): the trainer's alternative to composing it from `select`,
//! `matmul` and `select_assign` (whose autodiff backward scatters and gathers every offset's
//! rows through generic tensor ops).
//!
//! - forward: `y = x ⊛ W`, the fused gather → GEMM → scatter-add per kernel offset;
//! - input gradient: the kernel map run backwards with each offset's kernel transposed;
//! - kernel gradient: `dW_k = gather(x, in_k)ᵀ · gather(dy, out_k)`.
//!
//! burn stays the framework: the operation is a backend extension (`#[backend_extension]`)
//! of the CPU backend (`Flex`) and its autodiff wrapper, so modules, records, optimiser and
//! checkpoints see ordinary tensors. Other backends (wgpu) keep the composed operation.

use std::borrow::Cow;
use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::tensor::{Tensor, TensorData};
use multigrasp_geometry::kernel_map::KernelMap;

use crate::fast::{sparse_conv, sparse_conv_input_grad, sparse_conv_weight_grad};

/// A kernel map on the host, shared by the forward and the backward of every convolution
/// that runs on it.
pub type SharedKernelMap = Arc<KernelMap>;

/// The three kernels of a sparse convolution on one backend's tensors.
pub trait SparseConvKernels: Backend {
    /// `x` `[num_in, cin]`, `weight` `[volume, cin, cout]` → `[num_out, cout]`.
    fn conv_forward(x: FloatTensor<Self>, weight: FloatTensor<Self>, map: &KernelMap) -> FloatTensor<Self>;
    /// `dy` `[num_out, cout]` → `dx` `[num_in, cin]`.
    fn conv_input_grad(dy: FloatTensor<Self>, weight: FloatTensor<Self>, map: &KernelMap) -> FloatTensor<Self>;
    /// `x`, `dy` → `dW` `[volume, cin, cout]`.
    fn conv_weight_grad(x: FloatTensor<Self>, dy: FloatTensor<Self>, map: &KernelMap) -> FloatTensor<Self>;
}

/// A contiguous f32 view of a CPU tensor (a copy only when it is strided).
fn host(t: &FlexTensor) -> Cow<'_, [f32]> {
    match t.as_slice::<f32>() {
        Some(s) => Cow::Borrowed(s),
        None => Cow::Owned(t.to_contiguous().as_slice::<f32>().map(<[f32]>::to_vec).unwrap_or_default()),
    }
}

fn flex_tensor(data: Vec<f32>, dims: &[usize]) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(data, dims.to_vec()))
}

/// `[volume, cin, cout]` of a kernel tensor.
fn kernel_dims(weight: &FlexTensor) -> [usize; 3] {
    weight.shape().dims::<3>()
}

impl SparseConvKernels for Flex {
    fn conv_forward(x: FloatTensor<Self>, weight: FloatTensor<Self>, map: &KernelMap) -> FloatTensor<Self> {
        let [_, cin, cout] = kernel_dims(&weight);
        let y = sparse_conv(&host(&x), &host(&weight), cin, cout, map);
        flex_tensor(y, &[map.num_out(), cout])
    }

    fn conv_input_grad(dy: FloatTensor<Self>, weight: FloatTensor<Self>, map: &KernelMap) -> FloatTensor<Self> {
        let [_, cin, cout] = kernel_dims(&weight);
        let dx = sparse_conv_input_grad(&host(&dy), &host(&weight), cin, cout, map);
        flex_tensor(dx, &[map.num_in(), cin])
    }

    fn conv_weight_grad(x: FloatTensor<Self>, dy: FloatTensor<Self>, map: &KernelMap) -> FloatTensor<Self> {
        let (cin, cout) = (x.shape()[1], dy.shape()[1]);
        let dw = sparse_conv_weight_grad(&host(&x), &host(&dy), cin, cout, map);
        flex_tensor(dw, &[map.volume(), cin, cout])
    }
}

/// The sparse convolution as a backend operation (routed by burn's dispatch).
#[backend_extension(Flex, Autodiff)]
pub trait SparseConvBackend: Backend {
    /// `x` `[num_in, cin]` ⊛ `weight` `[volume, cin, cout]` over `map` → `[num_out, cout]`.
    fn sparse_conv(x: FloatTensor<Self>, weight: FloatTensor<Self>, map: SharedKernelMap) -> FloatTensor<Self>;
}

impl SparseConvBackend for Flex {
    fn sparse_conv(x: FloatTensor<Self>, weight: FloatTensor<Self>, map: SharedKernelMap) -> FloatTensor<Self> {
        Self::conv_forward(x, weight, &map)
    }
}

/// The backward step of [`SparseConvBackend::sparse_conv`].
#[derive(Debug)]
struct SparseConvBackward;

impl<B: SparseConvKernels> Backward<B, 2> for SparseConvBackward {
    /// The forward's input, kernel and map.
    type State = (FloatTensor<B>, FloatTensor<B>, SharedKernelMap);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x, node_w] = ops.parents;
        let dy = grads.consume::<B>(&ops.node);
        let (x, weight, map) = ops.state;
        if let Some(node) = node_w {
            grads.register::<B>(node.id, B::conv_weight_grad(x, dy.clone(), &map));
        }
        if let Some(node) = node_x {
            grads.register::<B>(node.id, B::conv_input_grad(dy, weight, &map));
        }
    }
}

impl<B: SparseConvKernels, C: CheckpointStrategy> SparseConvBackend for Autodiff<B, C> {
    fn sparse_conv(x: FloatTensor<Self>, weight: FloatTensor<Self>, map: SharedKernelMap) -> FloatTensor<Self> {
        match SparseConvBackward.prepare::<C>([x.node(), weight.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (xp, wp) = (x.primitive().clone(), weight.primitive().clone());
                let y = B::conv_forward(xp.clone(), wp.clone(), &map);
                prep.finish((xp, wp, map), y)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::conv_forward(x.into_primitive(), weight.into_primitive(), &map)),
        }
    }
}

/// `x` `[num_in, cin]` ⊛ `weight` `[volume, cin, cout]` over `map` on the fast kernels, in the
/// autodiff graph when the tensors are. The tensors must live on the CPU (`Flex`) backend.
pub fn fast_sparse_conv(x: Tensor<2>, weight: Tensor<3>, map: SharedKernelMap) -> Tensor<2> {
    Tensor::from_dispatch(<Dispatch as SparseConvBackend>::sparse_conv(x.into_dispatch(), weight.into_dispatch(), map))
}
