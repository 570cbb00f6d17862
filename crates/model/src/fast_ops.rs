//! The backbone's sparse convolution and batch norm as burn operations with hand-written
//! backwards, on the fast path's kernels ([`crate::fast`]): the trainer's alternative to
//! composing them from `select`, `matmul` and `select_assign` (whose autodiff backward
//! scatters and gathers every offset's rows through generic tensor ops) and from burn's
//! `batch_norm_train` (which transposes the activations to channel-major and back).
//!
//! - convolution forward: `y = x ⊛ W`, the fused gather → GEMM → scatter-add per offset;
//! - its input gradient: the kernel map run backwards with each offset's kernel transposed,
//!   and its kernel gradient `dW_k = gather(x, in_k)ᵀ · gather(dy, out_k)`, in one pass that
//!   gathers each offset's `dy` rows once for both;
//! - batch norm with batch statistics over the voxel rows, and its gradient in one pass;
//! - batch norm, the residual add of a block's end and the ReLU after them as one operation
//!   (one pass forward, the ReLU's mask and the norm's gradient backward), so the graph holds
//!   one node where burn's composed ops hold three, each with its own pass and buffer.
//!
//! burn stays the framework: the operation is a backend extension (`#[backend_extension]`)
//! of the CPU backend (`Flex`) and its autodiff wrapper, so modules, records, optimiser and
//! checkpoints see ordinary tensors. Other backends (wgpu) keep the composed operation.

use std::borrow::Cow;
use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, NodeGuard, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::tensor::{Tensor, TensorData};
use multigrasp_geometry::kernel_map::KernelMap;

use crate::fast::{ConvGrads, norm, sparse_conv, sparse_conv_backward};

/// A kernel map on the host, shared by the forward and the backward of every convolution
/// that runs on it.
pub type SharedKernelMap = Arc<KernelMap>;

/// The kernels of the sparse convolution and the batch norm on one backend's tensors.
pub trait SparseConvKernels: Backend {
    /// `x` `[num_in, cin]`, `weight` `[volume, cin, cout]` → `[num_out, cout]`.
    fn conv_forward(x: FloatTensor<Self>, weight: FloatTensor<Self>, map: &KernelMap) -> FloatTensor<Self>;
    /// `dy` `[num_out, cout]` → (`dx` `[num_in, cin]`, `dW` `[volume, cin, cout]`), each
    /// where `want` asks for it.
    fn conv_backward(
        x: FloatTensor<Self>,
        dy: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        map: &KernelMap,
        want: ConvGrads,
    ) -> (Option<FloatTensor<Self>>, Option<FloatTensor<Self>>);
    /// `x` `[rows, c]` → `[2, c]`: the batch mean and biased variance per channel.
    fn moments(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// `(x − μ) · γ / sqrt(σ² + ε) + β` with `moments` `[2, c]` = (μ, σ²).
    fn norm_forward(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self>;
    /// `max(0, norm_forward(x, …) [+ residual])`.
    fn norm_relu_forward(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        residual: Option<FloatTensor<Self>>,
        epsilon: f64,
    ) -> FloatTensor<Self>;
    /// `dy` where the ReLU's output `y` is positive, 0 elsewhere.
    fn relu_grad(y: FloatTensor<Self>, dy: FloatTensor<Self>) -> FloatTensor<Self>;
    /// `(dx, dγ, dβ)` of [`Self::norm_forward`] when `moments` are `x`'s batch statistics;
    /// with `relu_out`, of the ReLU after it ([`Self::norm_relu_forward`] without a residual),
    /// `dy` being the gradient at the ReLU's output `relu_out`.
    fn norm_backward(
        x: FloatTensor<Self>,
        dy: FloatTensor<Self>,
        relu_out: Option<FloatTensor<Self>>,
        gamma: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        epsilon: f64,
    ) -> [FloatTensor<Self>; 3];
}

/// A contiguous f32 view of a CPU tensor (a copy only when it is strided). The model's float
/// tensors are all f32; another dtype would read as empty and fail the kernels' size checks.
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

    fn conv_backward(
        x: FloatTensor<Self>,
        dy: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        map: &KernelMap,
        want: ConvGrads,
    ) -> (Option<FloatTensor<Self>>, Option<FloatTensor<Self>>) {
        let [volume, cin, cout] = kernel_dims(&weight);
        let (dx, dw) = sparse_conv_backward(&host(&x), &host(&dy), &host(&weight), cin, cout, map, want);
        (want.input.then(|| flex_tensor(dx, &[map.num_in(), cin])), want.kernel.then(|| flex_tensor(dw, &[volume, cin, cout])))
    }

    fn moments(x: FloatTensor<Self>) -> FloatTensor<Self> {
        let c = x.shape()[1];
        let (mut mean, variance) = norm::row_moments(&host(&x), c);
        mean.extend(variance);
        flex_tensor(mean, &[2, c])
    }

    fn norm_forward(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        let c = x.shape()[1];
        let m = host(&moments);
        let inv_std = norm::inverse_std(&m[c..], epsilon);
        flex_tensor(norm::normalize(&host(&x), &m[..c], &inv_std, &host(&gamma), &host(&beta)), &[x.shape()[0], c])
    }

    fn norm_relu_forward(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        residual: Option<FloatTensor<Self>>,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        let c = x.shape()[1];
        let m = host(&moments);
        let inv_std = norm::inverse_std(&m[c..], epsilon);
        let r = residual.as_ref().map(host);
        let y = norm::normalize_relu(&host(&x), &m[..c], &inv_std, &host(&gamma), &host(&beta), r.as_deref());
        flex_tensor(y, &[x.shape()[0], c])
    }

    fn relu_grad(y: FloatTensor<Self>, dy: FloatTensor<Self>) -> FloatTensor<Self> {
        let dims = dy.shape().dims::<2>();
        flex_tensor(norm::relu_grad(&host(&y), &host(&dy)), &dims)
    }

    fn norm_backward(
        x: FloatTensor<Self>,
        dy: FloatTensor<Self>,
        relu_out: Option<FloatTensor<Self>>,
        gamma: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        epsilon: f64,
    ) -> [FloatTensor<Self>; 3] {
        let (rows, c) = (x.shape()[0], x.shape()[1]);
        let m = host(&moments);
        let inv_std = norm::inverse_std(&m[c..], epsilon);
        let (x, dy, gamma) = (host(&x), host(&dy), host(&gamma));
        let (dx, dgamma, dbeta) = match relu_out.as_ref().map(host) {
            Some(y) => norm::normalize_relu_grad(&x, &y, &dy, &m[..c], &inv_std, &gamma),
            None => norm::normalize_grad(&x, &dy, &m[..c], &inv_std, &gamma),
        };
        [flex_tensor(dx, &[rows, c]), flex_tensor(dgamma, &[c]), flex_tensor(dbeta, &[c])]
    }
}

/// The sparse convolution and batch norm as backend operations (routed by burn's dispatch).
#[backend_extension(Flex, Autodiff)]
pub trait SparseConvBackend: Backend {
    /// `x` `[num_in, cin]` ⊛ `weight` `[volume, cin, cout]` over `map` → `[num_out, cout]`.
    fn sparse_conv(x: FloatTensor<Self>, weight: FloatTensor<Self>, map: SharedKernelMap) -> FloatTensor<Self>;
    /// Batch mean and biased variance of `x`'s columns, `[2, c]`; not differentiated.
    fn batch_moments(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// Batch norm of `x` `[rows, c]` with its own batch statistics `moments` (from
    /// [`Self::batch_moments`]); differentiable in `x`, `gamma` and `beta`.
    fn batch_norm_rows(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self>;
    /// `max(0, batch_norm_rows(x, …))`: a batch norm followed by a ReLU; differentiable in
    /// `x`, `gamma` and `beta`.
    fn batch_norm_relu_rows(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self>;
    /// `max(0, batch_norm_rows(x, …) + residual)`: a residual block's end; differentiable in
    /// `x`, `gamma`, `beta` and `residual`.
    fn batch_norm_add_relu_rows(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        residual: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self>;
}

impl SparseConvBackend for Flex {
    fn sparse_conv(x: FloatTensor<Self>, weight: FloatTensor<Self>, map: SharedKernelMap) -> FloatTensor<Self> {
        Self::conv_forward(x, weight, &map)
    }

    fn batch_moments(x: FloatTensor<Self>) -> FloatTensor<Self> {
        Self::moments(x)
    }

    fn batch_norm_rows(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        Self::norm_forward(x, gamma, beta, moments, epsilon)
    }

    fn batch_norm_relu_rows(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        Self::norm_relu_forward(x, gamma, beta, moments, None, epsilon)
    }

    fn batch_norm_add_relu_rows(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        residual: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        Self::norm_relu_forward(x, gamma, beta, moments, Some(residual), epsilon)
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
        let want = ConvGrads { input: node_x.is_some(), kernel: node_w.is_some() };
        let (dx, dw) = B::conv_backward(x, dy, weight, &map, want);
        for (node, grad) in [(node_x, dx), (node_w, dw)] {
            if let (Some(node), Some(grad)) = (node, grad) {
                grads.register::<B>(node.id, grad);
            }
        }
    }
}

/// The backward step of [`SparseConvBackend::batch_norm_rows`].
#[derive(Debug)]
struct BatchNormBackward;

impl<B: SparseConvKernels> Backward<B, 3> for BatchNormBackward {
    /// The forward's input, scale, batch statistics and ε.
    type State = (FloatTensor<B>, FloatTensor<B>, FloatTensor<B>, f64);

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let [node_x, node_gamma, node_beta] = ops.parents;
        let dy = grads.consume::<B>(&ops.node);
        let (x, gamma, moments, epsilon) = ops.state;
        let [dx, dgamma, dbeta] = B::norm_backward(x, dy, None, gamma, moments, epsilon);
        for (node, grad) in [(node_x, dx), (node_gamma, dgamma), (node_beta, dbeta)] {
            if let Some(node) = node {
                grads.register::<B>(node.id, grad);
            }
        }
    }
}

/// The backward step of [`SparseConvBackend::batch_norm_relu_rows`]: parents `x`, `γ`, `β`
/// (`N` = 3) and the residual (`N` = 4), whose gradient is the ReLU's input gradient.
#[derive(Debug)]
struct BatchNormReluBackward;

impl<B: SparseConvKernels, const N: usize> Backward<B, N> for BatchNormReluBackward {
    /// The forward's input, scale, batch statistics, output and ε.
    type State = (FloatTensor<B>, FloatTensor<B>, FloatTensor<B>, FloatTensor<B>, f64);

    fn backward(self, ops: Ops<Self::State, N>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let dy = grads.consume::<B>(&ops.node);
        let (x, gamma, moments, y, epsilon) = ops.state;
        // With a residual its gradient is the ReLU's input gradient, so that one is made;
        // without, the norm's gradient applies the ReLU's mask as it reads `dy`.
        let (norm_grads, residual) = if N > 3 {
            let g = B::relu_grad(y, dy);
            (B::norm_backward(x, g.clone(), None, gamma, moments, epsilon), Some(g))
        } else {
            (B::norm_backward(x, dy, Some(y), gamma, moments, epsilon), None)
        };
        let [dx, dgamma, dbeta] = norm_grads;
        for (node, grad) in ops.parents.into_iter().zip([Some(dx), Some(dgamma), Some(dbeta), residual]) {
            if let (Some(node), Some(grad)) = (node, grad) {
                grads.register::<B>(node.id, grad);
            }
        }
    }
}

/// [`SparseConvBackend::batch_norm_relu_rows`] in the graph of `nodes` (`x`, `γ`, `β` and the
/// residual's when there is one).
fn norm_relu_node<B: SparseConvKernels, C: CheckpointStrategy, const N: usize>(
    nodes: [NodeGuard; N],
    [x, gamma, beta, moments]: [FloatTensor<B>; 4],
    residual: Option<FloatTensor<B>>,
    epsilon: f64,
) -> FloatTensor<Autodiff<B, C>> {
    match BatchNormReluBackward.prepare::<C>(nodes).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let y = B::norm_relu_forward(x.clone(), gamma.clone(), beta, moments.clone(), residual, epsilon);
            prep.finish((x, gamma, moments, y.clone(), epsilon), y)
        }
        OpsKind::UnTracked(prep) => prep.finish(B::norm_relu_forward(x, gamma, beta, moments, residual, epsilon)),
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

    fn batch_moments(x: FloatTensor<Self>) -> FloatTensor<Self> {
        FloatTensor::<Self>::new(B::moments(x.into_primitive()))
    }

    fn batch_norm_rows(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        let m = moments.into_primitive();
        match BatchNormBackward.prepare::<C>([x.node(), gamma.node(), beta.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (xp, gp) = (x.primitive().clone(), gamma.primitive().clone());
                let y = B::norm_forward(xp.clone(), gp.clone(), beta.into_primitive(), m.clone(), epsilon);
                prep.finish((xp, gp, m, epsilon), y)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(B::norm_forward(x.into_primitive(), gamma.into_primitive(), beta.into_primitive(), m, epsilon))
            }
        }
    }

    fn batch_norm_relu_rows(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        let nodes = [x.node(), gamma.node(), beta.node()];
        let inputs = [x.into_primitive(), gamma.into_primitive(), beta.into_primitive(), moments.into_primitive()];
        norm_relu_node::<B, C, 3>(nodes, inputs, None, epsilon)
    }

    fn batch_norm_add_relu_rows(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        moments: FloatTensor<Self>,
        residual: FloatTensor<Self>,
        epsilon: f64,
    ) -> FloatTensor<Self> {
        let nodes = [x.node(), gamma.node(), beta.node(), residual.node()];
        let inputs = [x.into_primitive(), gamma.into_primitive(), beta.into_primitive(), moments.into_primitive()];
        norm_relu_node::<B, C, 4>(nodes, inputs, Some(residual.into_primitive()), epsilon)
    }
}

/// The batch mean and biased variance of `x`'s columns, `[c]` each, outside the graph (for
/// the running averages), and as the `[2, c]` tensor the operations take.
fn batch_statistics(x: &Tensor<2>) -> (FloatTensor<Dispatch>, Tensor<1>, Tensor<1>) {
    let c = x.dims()[1];
    let moments = <Dispatch as SparseConvBackend>::batch_moments(x.clone().into_dispatch());
    let stats = Tensor::<2>::from_dispatch(moments.clone());
    (moments, stats.clone().narrow(0, 0, 1).reshape([c]), stats.narrow(0, 1, 1).reshape([c]))
}

/// Batch norm of `x` `[rows, c]` with its batch statistics, on the fast kernels, in the
/// autodiff graph when the tensors are (the gradient includes the statistics' dependence on
/// `x`); also the statistics, `[c]` mean and biased variance, outside the graph (for the
/// running averages). The tensors must live on the CPU (`Flex`) backend.
pub fn fast_batch_norm(x: Tensor<2>, gamma: Tensor<1>, beta: Tensor<1>, epsilon: f64) -> (Tensor<2>, Tensor<1>, Tensor<1>) {
    let (moments, mean, variance) = batch_statistics(&x);
    let y = Tensor::from_dispatch(<Dispatch as SparseConvBackend>::batch_norm_rows(
        x.into_dispatch(),
        gamma.into_dispatch(),
        beta.into_dispatch(),
        moments,
        epsilon,
    ));
    (y, mean, variance)
}

/// `max(0, bn(x) [+ residual])` as one operation ([`fast_batch_norm`], then the residual and
/// the ReLU), with the batch statistics for the running averages.
pub fn fast_batch_norm_relu(
    x: Tensor<2>,
    gamma: Tensor<1>,
    beta: Tensor<1>,
    residual: Option<Tensor<2>>,
    epsilon: f64,
) -> (Tensor<2>, Tensor<1>, Tensor<1>) {
    let (moments, mean, variance) = batch_statistics(&x);
    let (x, gamma, beta) = (x.into_dispatch(), gamma.into_dispatch(), beta.into_dispatch());
    let y = match residual {
        None => <Dispatch as SparseConvBackend>::batch_norm_relu_rows(x, gamma, beta, moments, epsilon),
        Some(r) => <Dispatch as SparseConvBackend>::batch_norm_add_relu_rows(x, gamma, beta, moments, r.into_dispatch(), epsilon),
    };
    (Tensor::from_dispatch(y), mean, variance)
}

/// `x` `[num_in, cin]` ⊛ `weight` `[volume, cin, cout]` over `map` on the fast kernels, in the
/// autodiff graph when the tensors are. The tensors must live on the CPU (`Flex`) backend.
pub fn fast_sparse_conv(x: Tensor<2>, weight: Tensor<3>, map: SharedKernelMap) -> Tensor<2> {
    Tensor::from_dispatch(<Dispatch as SparseConvBackend>::sparse_conv(x.into_dispatch(), weight.into_dispatch(), map))
}
