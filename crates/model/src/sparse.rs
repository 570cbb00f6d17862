//! Sparse convolution, batch norm and pointwise layers on burn tensors: the trainable
//! definition of the network (the fast path in [`crate::fast`] reproduces it on plain buffers).
//!
//! Features of a sparse tensor are a dense `[num_voxels, channels]` matrix whose rows follow
//! the voxel order of a [`multigrasp_geometry::kernel_map::CoordinateSet`]. A convolution is a
//! gather–GEMM–scatter over a [`KernelMap`]: `out[out_k[j]] += in[in_k[j]] · W[k]`
//! (MinkowskiEngine semantics, SPEC §3), written with burn's `select`, `matmul` and
//! `select_assign(Add)` so autodiff derives the backward pass ([`BackboneOps::Composed`], the
//! reference); the trainer runs it, and batch norm with batch statistics, as the fast
//! operations of [`crate::fast_ops`] instead ([`BackboneOps::Fast`]).

use burn::backend::DispatchDevice;
use burn::module::{Module, Param, RunningState};
use burn::nn::BatchNorm;
use burn::tensor::activation::relu;
use burn::tensor::{Device, IndexingUpdateOp, Int, Tensor, TensorData};
use multigrasp_geometry::kernel_map::KernelMap;

use crate::config::{BN_EPSILON, BN_MOMENTUM};
use crate::error::{ModelError, Result};
use crate::fast_ops::{SharedKernelMap, fast_batch_norm, fast_batch_norm_relu, fast_sparse_conv};
use crate::state::{Init, ParamSource, ParamTensor, StateDict};

/// Reads a float tensor back into a row-major `Vec<f32>`.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>> {
    t.into_data().try_into_vec::<f32>().map_err(|e| ModelError::Tensor(format!("{e:?}")))
}

/// A `[rows, cols]` float tensor from row-major data.
pub fn matrix(data: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(data, [rows, cols]), device)
}

/// A 1-D index tensor.
pub fn indices(idx: &[u32], device: &Device) -> Tensor<1, Int> {
    let v: Vec<i64> = idx.iter().map(|&i| i as i64).collect();
    let n = v.len();
    Tensor::from_data(TensorData::new(v, [n]), device)
}

/// How the burn modules run the backbone's sparse convolutions and (in training mode) its
/// batch norms.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BackboneOps {
    /// Composed from burn's `select`, `matmul` and `select_assign`, and burn's batch norm
    /// (any backend; autodiff derives the backward): the reference definition.
    #[default]
    Composed,
    /// Operations on the fast path's kernels with hand-written backwards
    /// ([`crate::fast_ops`]); on the CPU (`Flex`) backend only, others fall back to
    /// [`BackboneOps::Composed`].
    Fast,
}

impl BackboneOps {
    /// What runs on `device`: [`BackboneOps::Fast`] needs the CPU backend.
    pub fn on(self, device: &Device) -> Self {
        match (self, device.clone().inner().as_dispatch()) {
            (BackboneOps::Fast, DispatchDevice::Flex(_)) => BackboneOps::Fast,
            _ => BackboneOps::Composed,
        }
    }
}

/// All pairs of a kernel map concatenated in offset order, as index tensors on the device.
#[derive(Debug, Clone)]
struct IndexPairs {
    in_rows: Tensor<1, Int>,
    out_rows: Tensor<1, Int>,
    /// Pairs per kernel offset.
    counts: Vec<usize>,
}

/// A kernel map where a convolution's operation reads it.
#[derive(Debug, Clone)]
enum MapPairs {
    /// For the composed operation.
    Indices(Box<IndexPairs>),
    /// The host map the fast operation runs on.
    Host(SharedKernelMap),
}

/// A kernel map prepared for the convolutions on one device.
#[derive(Debug, Clone)]
pub struct DeviceKernelMap {
    pairs: MapPairs,
    volume: usize,
    num_pairs: usize,
    num_in: usize,
    num_out: usize,
}

impl DeviceKernelMap {
    /// The map for the composed operation.
    pub fn new(map: &KernelMap, device: &Device) -> Self {
        let mut ins = Vec::with_capacity(map.num_pairs());
        let mut outs = Vec::with_capacity(map.num_pairs());
        let mut counts = Vec::with_capacity(map.volume());
        for k in 0..map.volume() {
            let (i, o) = map.pairs(k);
            ins.extend_from_slice(i);
            outs.extend_from_slice(o);
            counts.push(i.len());
        }
        let pairs = MapPairs::Indices(Box::new(IndexPairs { in_rows: indices(&ins, device), out_rows: indices(&outs, device), counts }));
        Self { pairs, volume: map.volume(), num_pairs: map.num_pairs(), num_in: map.num_in(), num_out: map.num_out() }
    }

    /// The map for the operations `ops` runs on `device`.
    pub fn with_ops(map: &SharedKernelMap, device: &Device, ops: BackboneOps) -> Self {
        match ops.on(device) {
            BackboneOps::Composed => Self::new(map, device),
            BackboneOps::Fast => Self {
                pairs: MapPairs::Host(map.clone()),
                volume: map.volume(),
                num_pairs: map.num_pairs(),
                num_in: map.num_in(),
                num_out: map.num_out(),
            },
        }
    }

    pub fn volume(&self) -> usize {
        self.volume
    }

    pub fn num_out(&self) -> usize {
        self.num_out
    }

    pub fn num_in(&self) -> usize {
        self.num_in
    }

    pub fn num_pairs(&self) -> usize {
        self.num_pairs
    }

    /// The operations this map was prepared for.
    pub fn ops(&self) -> BackboneOps {
        match self.pairs {
            MapPairs::Indices(_) => BackboneOps::Composed,
            MapPairs::Host(_) => BackboneOps::Fast,
        }
    }
}

/// Sparse 3D convolution with a MinkowskiEngine kernel `[K³, in, out]` and optional bias.
#[derive(Module, Debug)]
pub struct SparseConv3d {
    pub kernel: Param<Tensor<3>>,
    pub bias: Option<Param<Tensor<2>>>,
    pub kernel_volume: usize,
    pub in_channels: usize,
    pub out_channels: usize,
}

/// Shape of a sparse convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SparseConvConfig {
    pub in_channels: usize,
    pub out_channels: usize,
    pub kernel_size: u32,
    pub bias: bool,
}

impl SparseConvConfig {
    pub fn new(in_channels: usize, out_channels: usize, kernel_size: u32) -> Self {
        Self { in_channels, out_channels, kernel_size, bias: false }
    }

    pub fn with_bias(mut self, bias: bool) -> Self {
        self.bias = bias;
        self
    }

    pub fn volume(&self) -> usize {
        (self.kernel_size as usize).pow(3)
    }

    /// Checkpoint shape of the kernel: `[K³, in, out]`, or `[in, out]` for a 1×1 kernel.
    pub fn kernel_shape(&self) -> Vec<usize> {
        if self.volume() == 1 {
            vec![self.in_channels, self.out_channels]
        } else {
            vec![self.volume(), self.in_channels, self.out_channels]
        }
    }

    /// Builds the layer, parameters named `{prefix}.kernel` / `{prefix}.bias`.
    pub fn init(&self, prefix: &str, src: &mut ParamSource<'_>, device: &Device) -> Result<SparseConv3d> {
        let kv = self.volume();
        let fan_in = kv * self.in_channels;
        let k = src.take(&format!("{prefix}.kernel"), &self.kernel_shape(), Init::KaimingUniform { fan_in })?;
        let kernel = Tensor::from_data(TensorData::new(k, [kv, self.in_channels, self.out_channels]), device);
        let bias = if self.bias {
            let b = src.take(&format!("{prefix}.bias"), &[1, self.out_channels], Init::TorchDefault { fan_in })?;
            Some(Param::from_tensor(matrix(b, 1, self.out_channels, device)))
        } else {
            None
        };
        Ok(SparseConv3d {
            kernel: Param::from_tensor(kernel),
            bias,
            kernel_volume: kv,
            in_channels: self.in_channels,
            out_channels: self.out_channels,
        })
    }
}

impl SparseConv3d {
    /// `x`: `[map.num_in, in]` → `[map.num_out, out]`. The map must match the kernel volume.
    pub fn forward(&self, x: Tensor<2>, map: &DeviceKernelMap) -> Tensor<2> {
        debug_assert_eq!(map.volume(), self.kernel_volume, "kernel map / kernel volume");
        debug_assert_eq!(x.dims()[0], map.num_in, "kernel map / input rows");
        let out = match &map.pairs {
            MapPairs::Host(host) => fast_sparse_conv(x, self.kernel.val(), host.clone()),
            MapPairs::Indices(pairs) => self.composed(x, map.num_out, pairs),
        };
        match &self.bias {
            Some(b) => out + b.val(),
            None => out,
        }
    }

    /// `Σ_k scatter(gather(x, in_k) · W_k, out_k)` from burn's differentiable operations.
    fn composed(&self, x: Tensor<2>, num_out: usize, pairs: &IndexPairs) -> Tensor<2> {
        let IndexPairs { in_rows, out_rows, counts } = pairs;
        let device = x.device();
        let mut out = Tensor::<2>::zeros([num_out, self.out_channels], &device);
        if counts.iter().any(|&n| n > 0) {
            let gathered = x.select(0, in_rows.clone());
            let weight = self.kernel.val();
            let mut parts = Vec::with_capacity(counts.len());
            let mut start = 0;
            for (k, &n) in counts.iter().enumerate() {
                if n == 0 {
                    continue;
                }
                let g = gathered.clone().narrow(0, start, n);
                let w = weight.clone().narrow(0, k, 1).reshape([self.in_channels, self.out_channels]);
                parts.push(g.matmul(w));
                start += n;
            }
            let products = Tensor::cat(parts, 0);
            out = out.select_assign(0, out_rows.clone(), products, IndexingUpdateOp::Add);
        }
        out
    }

    pub fn export(&self, prefix: &str, out: &mut StateDict) -> Result<()> {
        let shape = if self.kernel_volume == 1 {
            vec![self.in_channels, self.out_channels]
        } else {
            vec![self.kernel_volume, self.in_channels, self.out_channels]
        };
        out.insert(format!("{prefix}.kernel"), ParamTensor::new(shape, to_vec(self.kernel.val())?)?);
        if let Some(b) = &self.bias {
            out.insert(format!("{prefix}.bias"), ParamTensor::new(vec![1, self.out_channels], to_vec(b.val())?)?);
        }
        Ok(())
    }
}

/// MinkowskiEngine's `MinkowskiBatchNorm` (an `nn.BatchNorm1d` named `bn`) over voxel rows;
/// also pointnet2's `BatchNorm2d` wrapper, which nests the same way.
#[derive(Module, Debug)]
pub struct SparseBatchNorm {
    pub bn: BatchNorm,
}

impl SparseBatchNorm {
    /// Parameters `{prefix}.bn.{weight,bias,running_mean,running_var}`.
    pub fn init(channels: usize, prefix: &str, src: &mut ParamSource<'_>, device: &Device) -> Result<Self> {
        let p = format!("{prefix}.bn");
        let mut vec1 = |suffix: &str, init: Init| -> Result<Tensor<1>> {
            let v = src.take(&format!("{p}.{suffix}"), &[channels], init)?;
            Ok(Tensor::from_data(TensorData::new(v, [channels]), device))
        };
        let gamma = vec1("weight", Init::Ones)?;
        let beta = vec1("bias", Init::Zeros)?;
        let mean = vec1("running_mean", Init::Zeros)?;
        let var = vec1("running_var", Init::Ones)?;
        Ok(Self {
            bn: BatchNorm {
                gamma: Param::from_tensor(gamma),
                beta: Param::from_tensor(beta),
                training: Param::from_bool(true),
                running_mean: RunningState::new(mean),
                running_var: RunningState::new(var),
                momentum: BN_MOMENTUM,
                epsilon: BN_EPSILON,
            },
        })
    }

    /// `[rows, C]` → `[rows, C]`; batch statistics on an autodiff device in training mode,
    /// running statistics otherwise.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.bn.forward(x)
    }

    /// Whether `ops` puts this norm's forward on `x` on the fast kernels: in training mode
    /// on an autodiff device (`ops` already resolved for the device, [`BackboneOps::on`]).
    fn on_fast_kernels(&self, x: &Tensor<2>, ops: BackboneOps) -> bool {
        ops == BackboneOps::Fast && x.device().is_autodiff() && self.bn.training.is_enabled()
    }

    /// [`Self::forward`] with the batch-statistics path on the fast kernels when `ops` says
    /// so; the running statistics are updated as burn's `BatchNorm` updates them.
    pub fn forward_with(&self, x: Tensor<2>, ops: BackboneOps) -> Tensor<2> {
        if !self.on_fast_kernels(&x, ops) {
            return self.bn.forward(x);
        }
        let (y, mean, variance) = fast_batch_norm(x, self.bn.gamma.val(), self.bn.beta.val(), self.bn.epsilon);
        self.update_running(mean, variance, &y.device());
        y
    }

    /// `relu(forward(x) [+ residual])`: a norm followed by a ReLU, or a residual block's end;
    /// one operation on the fast kernels when `ops` says so ([`Self::forward_with`]).
    pub fn forward_relu_with(&self, x: Tensor<2>, residual: Option<Tensor<2>>, ops: BackboneOps) -> Tensor<2> {
        if !self.on_fast_kernels(&x, ops) {
            let y = self.bn.forward(x);
            return relu(match residual {
                Some(r) => y + r,
                None => y,
            });
        }
        let (y, mean, variance) = fast_batch_norm_relu(x, self.bn.gamma.val(), self.bn.beta.val(), residual, self.bn.epsilon);
        self.update_running(mean, variance, &y.device());
        y
    }

    /// Moves the running statistics towards a batch's, as burn's `BatchNorm` does.
    fn update_running(&self, mean: Tensor<1>, variance: Tensor<1>, device: &Device) {
        let m = self.bn.momentum;
        let running = |state: &RunningState<Tensor<1>>, batch: Tensor<1>| {
            state.value_sync().to_device(device).mul_scalar(1.0 - m).add(batch.detach().mul_scalar(m)).detach()
        };
        self.bn.running_mean.update(running(&self.bn.running_mean, mean));
        self.bn.running_var.update(running(&self.bn.running_var, variance));
    }

    pub fn channels(&self) -> usize {
        self.bn.gamma.val().dims()[0]
    }

    pub fn export(&self, prefix: &str, out: &mut StateDict) -> Result<()> {
        let c = self.channels();
        let p = format!("{prefix}.bn");
        for (suffix, t) in [
            ("weight", self.bn.gamma.val()),
            ("bias", self.bn.beta.val()),
            ("running_mean", self.bn.running_mean.value()),
            ("running_var", self.bn.running_var.value()),
        ] {
            out.insert(format!("{p}.{suffix}"), ParamTensor::new(vec![c], to_vec(t)?)?);
        }
        Ok(())
    }
}

/// A 1×1 convolution over points (PyTorch `Conv1d(k=1)` / `Conv2d(1×1)`), weight `[out, in]`.
#[derive(Module, Debug)]
pub struct Pointwise {
    pub weight: Param<Tensor<2>>,
    pub bias: Option<Param<Tensor<1>>>,
    /// Trailing singleton axes of the PyTorch weight (1 for Conv1d, 2 for Conv2d).
    pub torch_spatial_dims: usize,
}

impl Pointwise {
    /// Parameters `{prefix}.weight` `[out, in, 1…]` and `{prefix}.bias` `[out]`.
    pub fn init(
        in_channels: usize,
        out_channels: usize,
        bias: bool,
        torch_spatial_dims: usize,
        prefix: &str,
        src: &mut ParamSource<'_>,
        device: &Device,
    ) -> Result<Self> {
        let mut shape = vec![out_channels, in_channels];
        shape.extend(std::iter::repeat_n(1, torch_spatial_dims));
        let fan_in = in_channels;
        let w = src.take(&format!("{prefix}.weight"), &shape, Init::TorchDefault { fan_in })?;
        let weight = Param::from_tensor(matrix(w, out_channels, in_channels, device));
        let bias = if bias {
            let b = src.take(&format!("{prefix}.bias"), &[out_channels], Init::TorchDefault { fan_in })?;
            Some(Param::from_tensor(Tensor::from_data(TensorData::new(b, [out_channels]), device)))
        } else {
            None
        };
        Ok(Self { weight, bias, torch_spatial_dims })
    }

    /// `[rows, in]` → `[rows, out]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let y = x.matmul(self.weight.val().transpose());
        match &self.bias {
            Some(b) => y + b.val().unsqueeze::<2>(),
            None => y,
        }
    }

    pub fn export(&self, prefix: &str, out: &mut StateDict) -> Result<()> {
        let [o, i] = self.weight.val().dims();
        let mut shape = vec![o, i];
        shape.extend(std::iter::repeat_n(1, self.torch_spatial_dims));
        out.insert(format!("{prefix}.weight"), ParamTensor::new(shape, to_vec(self.weight.val())?)?);
        if let Some(b) = &self.bias {
            out.insert(format!("{prefix}.bias"), ParamTensor::new(vec![o], to_vec(b.val())?)?);
        }
        Ok(())
    }
}
