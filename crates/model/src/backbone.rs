//! MinkUNet14D (SPEC §3): a sparse-voxel U-Net with one BasicBlock per stage, exactly the
//! layer plan and state-dict names of GSNet's `backbone` (MinkowskiEngine `minkunet.py`).

use burn::module::Module;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use crate::config::{BLOCK_KERNEL, BackboneConfig, INPUT_CHANNELS, NUM_LEVELS, STEM_KERNEL};
use crate::error::Result;
use crate::geometry::SparseGeometry;
use crate::sparse::{DeviceKernelMap, SparseBatchNorm, SparseConv3d, SparseConvConfig};
use crate::state::{ParamSource, StateDict};

/// Kernel size and stride of the down- and up-sampling convolutions.
pub const RESAMPLE_KERNEL: u32 = 2;

/// The kernel maps of a [`SparseGeometry`] on a device.
#[derive(Debug, Clone)]
pub struct DeviceGeometry {
    pub level_sizes: Vec<usize>,
    pub stem: DeviceKernelMap,
    pub sub: Vec<DeviceKernelMap>,
    pub down: Vec<DeviceKernelMap>,
    pub up: Vec<DeviceKernelMap>,
}

impl DeviceGeometry {
    pub fn new(g: &SparseGeometry, device: &Device) -> Self {
        Self {
            level_sizes: g.level_sizes.clone(),
            stem: DeviceKernelMap::new(&g.stem, device),
            sub: g.sub.iter().map(|m| DeviceKernelMap::new(m, device)).collect(),
            down: g.down.iter().map(|m| DeviceKernelMap::new(m, device)).collect(),
            up: g.up.iter().map(|m| DeviceKernelMap::new(m, device)).collect(),
        }
    }
}

/// 1×1 projection + BN on the residual path when a block changes width
/// (`downsample.0`, `downsample.1` in PyTorch's `nn.Sequential`).
#[derive(Module, Debug)]
pub struct Downsample {
    pub conv: SparseConv3d,
    pub norm: SparseBatchNorm,
}

/// conv3-BN-ReLU-conv3-BN + residual, ReLU.
#[derive(Module, Debug)]
pub struct BasicBlock {
    pub conv1: SparseConv3d,
    pub norm1: SparseBatchNorm,
    pub conv2: SparseConv3d,
    pub norm2: SparseBatchNorm,
    pub downsample: Option<Downsample>,
}

impl BasicBlock {
    pub fn init(cin: usize, cout: usize, prefix: &str, src: &mut ParamSource<'_>, device: &Device) -> Result<Self> {
        let conv1 = SparseConvConfig::new(cin, cout, BLOCK_KERNEL).init(&format!("{prefix}.conv1"), src, device)?;
        let norm1 = SparseBatchNorm::init(cout, &format!("{prefix}.norm1"), src, device)?;
        let conv2 = SparseConvConfig::new(cout, cout, BLOCK_KERNEL).init(&format!("{prefix}.conv2"), src, device)?;
        let norm2 = SparseBatchNorm::init(cout, &format!("{prefix}.norm2"), src, device)?;
        let downsample = if cin != cout {
            Some(Downsample {
                conv: SparseConvConfig::new(cin, cout, 1).init(&format!("{prefix}.downsample.0"), src, device)?,
                norm: SparseBatchNorm::init(cout, &format!("{prefix}.downsample.1"), src, device)?,
            })
        } else {
            None
        };
        Ok(Self { conv1, norm1, conv2, norm2, downsample })
    }

    /// `sub` is the kernel-3 map of the block's level (the 1×1 residual projection needs none).
    pub fn forward(&self, x: Tensor<2>, sub: &DeviceKernelMap) -> Tensor<2> {
        let residual = match &self.downsample {
            Some(d) => d.norm.forward(pointwise_sparse(&d.conv, x.clone())),
            None => x.clone(),
        };
        let h = relu(self.norm1.forward(self.conv1.forward(x, sub)));
        let h = self.norm2.forward(self.conv2.forward(h, sub));
        relu(h + residual)
    }

    pub fn export(&self, prefix: &str, out: &mut StateDict) -> Result<()> {
        self.conv1.export(&format!("{prefix}.conv1"), out)?;
        self.norm1.export(&format!("{prefix}.norm1"), out)?;
        self.conv2.export(&format!("{prefix}.conv2"), out)?;
        self.norm2.export(&format!("{prefix}.norm2"), out)?;
        if let Some(d) = &self.downsample {
            d.conv.export(&format!("{prefix}.downsample.0"), out)?;
            d.norm.export(&format!("{prefix}.downsample.1"), out)?;
        }
        Ok(())
    }
}

/// A 1×1 sparse convolution is a plain matmul on the voxel rows (identity kernel map).
pub fn pointwise_sparse(conv: &SparseConv3d, x: Tensor<2>) -> Tensor<2> {
    let w = conv.kernel.val().reshape([conv.in_channels, conv.out_channels]);
    let y = x.matmul(w);
    match &conv.bias {
        Some(b) => y + b.val(),
        None => y,
    }
}

/// Names of the down-sampling convolutions and their BNs, by level.
pub const DOWN_NAMES: [(&str, &str); 4] = [("conv1p1s2", "bn1"), ("conv2p2s2", "bn2"), ("conv3p4s2", "bn3"), ("conv4p8s2", "bn4")];
/// Names of the transposed convolutions and their BNs, coarsest first.
pub const UP_NAMES: [(&str, &str); 4] =
    [("convtr4p16s2", "bntr4"), ("convtr5p8s2", "bntr5"), ("convtr6p4s2", "bntr6"), ("convtr7p2s2", "bntr7")];

/// Per-stage layer plan: `(input channels, output channels)` of each conv, derived from the
/// config; shared by the burn module, the fast path and the FLOP counter.
#[derive(Clone, Debug, PartialEq)]
pub struct BackbonePlan {
    pub init_dim: usize,
    pub planes: [usize; 8],
    pub out_channels: usize,
}

impl BackbonePlan {
    pub fn new(cfg: &BackboneConfig) -> Self {
        Self { init_dim: cfg.init_dim(), planes: cfg.planes(), out_channels: cfg.out_channels }
    }

    /// Channels entering down-sampling conv `i` (0..4): the previous stage's width.
    pub fn down_channels(&self, i: usize) -> usize {
        if i == 0 { self.init_dim } else { self.planes[i - 1] }
    }

    /// `(input, output)` of encoder block `i` (0..4).
    pub fn encoder_block(&self, i: usize) -> (usize, usize) {
        (self.down_channels(i), self.planes[i])
    }

    /// `(input, output)` of transposed conv `j` (0..4, coarsest first).
    pub fn up_conv(&self, j: usize) -> (usize, usize) {
        let cin = if j == 0 { self.planes[3] } else { self.planes[3 + j] };
        (cin, self.planes[4 + j])
    }

    /// Width of the skip connection concatenated after transposed conv `j`.
    pub fn skip_channels(&self, j: usize) -> usize {
        match j {
            0 => self.planes[2],
            1 => self.planes[1],
            2 => self.planes[0],
            _ => self.init_dim,
        }
    }

    /// `(input, output)` of decoder block `j` (0..4): up width + skip width → up width.
    pub fn decoder_block(&self, j: usize) -> (usize, usize) {
        (self.planes[4 + j] + self.skip_channels(j), self.planes[4 + j])
    }

    pub fn final_in(&self) -> usize {
        self.planes[7]
    }
}

/// MinkUNet14D.
#[derive(Module, Debug)]
pub struct MinkUNet14D {
    pub conv0p1s1: SparseConv3d,
    pub bn0: SparseBatchNorm,
    pub down: Vec<SparseConv3d>,
    pub down_bn: Vec<SparseBatchNorm>,
    /// block1..block4.
    pub encoder: Vec<BasicBlock>,
    pub up: Vec<SparseConv3d>,
    pub up_bn: Vec<SparseBatchNorm>,
    /// block5..block8.
    pub decoder: Vec<BasicBlock>,
    pub final_conv: SparseConv3d,
}

impl MinkUNet14D {
    /// Parameters under `{prefix}.` (GSNet: `backbone`).
    pub fn init(cfg: &BackboneConfig, prefix: &str, src: &mut ParamSource<'_>, device: &Device) -> Result<Self> {
        let plan = BackbonePlan::new(cfg);
        let p = |n: &str| format!("{prefix}.{n}");
        let conv0p1s1 = SparseConvConfig::new(INPUT_CHANNELS, plan.init_dim, STEM_KERNEL).init(&p("conv0p1s1"), src, device)?;
        let bn0 = SparseBatchNorm::init(plan.init_dim, &p("bn0"), src, device)?;
        let mut down = Vec::new();
        let mut down_bn = Vec::new();
        let mut encoder = Vec::new();
        for (i, (conv, bn)) in DOWN_NAMES.iter().enumerate() {
            let c = plan.down_channels(i);
            down.push(SparseConvConfig::new(c, c, RESAMPLE_KERNEL).init(&p(conv), src, device)?);
            down_bn.push(SparseBatchNorm::init(c, &p(bn), src, device)?);
            let (bi, bo) = plan.encoder_block(i);
            encoder.push(BasicBlock::init(bi, bo, &p(&format!("block{}.0", i + 1)), src, device)?);
        }
        let mut up = Vec::new();
        let mut up_bn = Vec::new();
        let mut decoder = Vec::new();
        for (j, (conv, bn)) in UP_NAMES.iter().enumerate() {
            let (ci, co) = plan.up_conv(j);
            up.push(SparseConvConfig::new(ci, co, RESAMPLE_KERNEL).init(&p(conv), src, device)?);
            up_bn.push(SparseBatchNorm::init(co, &p(bn), src, device)?);
            let (bi, bo) = plan.decoder_block(j);
            decoder.push(BasicBlock::init(bi, bo, &p(&format!("block{}.0", j + 5)), src, device)?);
        }
        let final_conv = SparseConvConfig::new(plan.final_in(), plan.out_channels, 1).with_bias(true).init(&p("final"), src, device)?;
        Ok(Self { conv0p1s1, bn0, down, down_bn, encoder, up, up_bn, decoder, final_conv })
    }

    /// All-ones input features `[V, 3]` → per-voxel features `[V, out_channels]`.
    pub fn forward(&self, x: Tensor<2>, g: &DeviceGeometry) -> Tensor<2> {
        debug_assert_eq!(g.level_sizes.len(), NUM_LEVELS);
        let out_p1 = relu(self.bn0.forward(self.conv0p1s1.forward(x, &g.stem)));
        let mut skips = vec![out_p1.clone()];
        let mut h = out_p1;
        for i in 0..4 {
            h = relu(self.down_bn[i].forward(self.down[i].forward(h, &g.down[i])));
            h = self.encoder[i].forward(h, &g.sub[i + 1]);
            if i < 3 {
                skips.push(h.clone());
            }
        }
        for j in 0..4 {
            let level = 3 - j;
            h = relu(self.up_bn[j].forward(self.up[j].forward(h, &g.up[level])));
            let skip = skips[level].clone();
            h = Tensor::cat(vec![h, skip], 1);
            h = self.decoder[j].forward(h, &g.sub[level]);
        }
        pointwise_sparse(&self.final_conv, h)
    }

    pub fn export(&self, prefix: &str, out: &mut StateDict) -> Result<()> {
        let p = |n: &str| format!("{prefix}.{n}");
        self.conv0p1s1.export(&p("conv0p1s1"), out)?;
        self.bn0.export(&p("bn0"), out)?;
        for (i, (conv, bn)) in DOWN_NAMES.iter().enumerate() {
            self.down[i].export(&p(conv), out)?;
            self.down_bn[i].export(&p(bn), out)?;
            self.encoder[i].export(&p(&format!("block{}.0", i + 1)), out)?;
        }
        for (j, (conv, bn)) in UP_NAMES.iter().enumerate() {
            self.up[j].export(&p(conv), out)?;
            self.up_bn[j].export(&p(bn), out)?;
            self.decoder[j].export(&p(&format!("block{}.0", j + 5)), out)?;
        }
        self.final_conv.export(&p("final"), out)
    }
}
