//! MinkUNet14D (SPEC §3): a sparse-voxel U-Net with one BasicBlock per stage, exactly the
//! layer plan and state-dict names of GSNet's `backbone` (MinkowskiEngine `minkunet.py`).

use burn::module::Module;
use burn::tensor::{Device, Tensor};

use crate::config::{BLOCK_KERNEL, BackboneConfig, INPUT_CHANNELS, NUM_LEVELS, STEM_KERNEL};
use crate::error::Result;
use crate::geometry::SparseGeometry;
use crate::sparse::{BackboneOps, DeviceKernelMap, SparseBatchNorm, SparseConv3d, SparseConvConfig};
use crate::state::{ParamSource, StateDict};

/// Kernel size and stride of the down- and up-sampling convolutions.
pub const RESAMPLE_KERNEL: u32 = 2;

/// The kernel maps of a [`SparseGeometry`] on a device.
#[derive(Debug, Clone)]
pub struct DeviceGeometry {
    pub level_sizes: Vec<usize>,
    /// The operations the stages run (resolved for the device).
    pub ops: BackboneOps,
    pub stem: DeviceKernelMap,
    pub sub: Vec<DeviceKernelMap>,
    pub down: Vec<DeviceKernelMap>,
    pub up: Vec<DeviceKernelMap>,
}

impl DeviceGeometry {
    /// The maps for the convolutions `ops` runs on `device`.
    pub fn new(g: &SparseGeometry, device: &Device, ops: BackboneOps) -> Self {
        let map = |m| DeviceKernelMap::with_ops(m, device, ops);
        Self {
            level_sizes: g.level_sizes.clone(),
            ops: ops.on(device),
            stem: map(&g.stem),
            sub: g.sub.iter().map(map).collect(),
            down: g.down.iter().map(map).collect(),
            up: g.up.iter().map(map).collect(),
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
        let ops = sub.ops();
        let residual = match &self.downsample {
            Some(d) => d.norm.forward_with(pointwise_sparse(&d.conv, x.clone()), ops),
            None => x.clone(),
        };
        let h = self.norm1.forward_relu_with(self.conv1.forward(x, sub), None, ops);
        self.norm2.forward_relu_with(self.conv2.forward(h, sub), Some(residual), ops)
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
const DOWN_NAMES: [(&str, &str); 4] = [("conv1p1s2", "bn1"), ("conv2p2s2", "bn2"), ("conv3p4s2", "bn3"), ("conv4p8s2", "bn4")];
/// Names of the transposed convolutions and their BNs, coarsest first.
const UP_NAMES: [(&str, &str); 4] =
    [("convtr4p16s2", "bntr4"), ("convtr5p8s2", "bntr5"), ("convtr6p4s2", "bntr6"), ("convtr7p2s2", "bntr7")];

/// The kernel map a stage's convolution runs on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StageMap {
    /// The stem's kernel-5 map at level 0.
    Stem,
    /// Down-sampling from level `i` to `i + 1`.
    Down(usize),
    /// Transposed convolution from level `l + 1` to `l`.
    Up(usize),
    /// A 1×1 convolution: the identity map, a plain matmul.
    Pointwise,
}

/// A stage's convolution: its state-dict name (under the backbone's prefix), kernel size,
/// widths, and the BN that follows it (then a ReLU), if any.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvSpec {
    pub name: String,
    pub norm: Option<String>,
    pub kernel: u32,
    pub cin: usize,
    pub cout: usize,
    pub bias: bool,
    pub map: StageMap,
}

impl ConvSpec {
    /// Kernel offsets.
    pub fn volume(&self) -> usize {
        (self.kernel as usize).pow(3)
    }
}

/// A stage's BasicBlock: its state-dict name and widths.
#[derive(Clone, Debug, PartialEq)]
pub struct BlockSpec {
    pub name: String,
    pub cin: usize,
    pub cout: usize,
}

/// One stage of the U-Net, in forward order: the convolution (BN and ReLU after it when
/// `conv.norm` is set), the skip of level `concat_skip` appended to its columns, then the
/// block on the kernel-3 map of `level`; the result is kept as `level`'s skip when
/// `keeps_skip`. The burn modules, the fast path's forward, profile and MAC count, and the
/// checkpoint names all come from this list.
#[derive(Clone, Debug, PartialEq)]
pub struct Stage {
    /// Name in profiles and FLOP tables: `stem`, `block1` … `block8`, `final`.
    pub name: String,
    /// Level of the stage's output (0 = the input voxels, 4 = the coarsest).
    pub level: usize,
    pub conv: ConvSpec,
    pub concat_skip: Option<usize>,
    pub block: Option<BlockSpec>,
    pub keeps_skip: bool,
}

/// Per-stage layer plan derived from the config: the widths of every convolution and the
/// [`Stage`] list.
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
    fn down_channels(&self, i: usize) -> usize {
        if i == 0 { self.init_dim } else { self.planes[i - 1] }
    }

    /// Width of the skip connection concatenated after transposed conv `j` (coarsest first).
    fn skip_channels(&self, j: usize) -> usize {
        match j {
            0 => self.planes[2],
            1 => self.planes[1],
            2 => self.planes[0],
            _ => self.init_dim,
        }
    }

    /// The stages in forward order: the stem, four encoder stages (down-sampling conv, then
    /// block1..block4), four decoder stages (transposed conv, skip, block5..block8), the final
    /// 1×1 projection.
    pub fn stages(&self) -> Vec<Stage> {
        let levels = NUM_LEVELS - 1;
        let mut out = vec![Stage {
            name: "stem".into(),
            level: 0,
            conv: ConvSpec {
                name: "conv0p1s1".into(),
                norm: Some("bn0".into()),
                kernel: STEM_KERNEL,
                cin: INPUT_CHANNELS,
                cout: self.init_dim,
                bias: false,
                map: StageMap::Stem,
            },
            concat_skip: None,
            block: None,
            keeps_skip: true,
        }];
        for (i, (conv, bn)) in DOWN_NAMES.iter().enumerate() {
            let c = self.down_channels(i);
            out.push(Stage {
                name: format!("block{}", i + 1),
                level: i + 1,
                conv: ConvSpec {
                    name: conv.to_string(),
                    norm: Some(bn.to_string()),
                    kernel: RESAMPLE_KERNEL,
                    cin: c,
                    cout: c,
                    bias: false,
                    map: StageMap::Down(i),
                },
                concat_skip: None,
                block: Some(BlockSpec { name: format!("block{}.0", i + 1), cin: c, cout: self.planes[i] }),
                // The coarsest level's output goes straight up.
                keeps_skip: i + 1 < levels,
            });
        }
        for (j, (conv, bn)) in UP_NAMES.iter().enumerate() {
            let level = levels - 1 - j;
            let cin = if j == 0 { self.planes[3] } else { self.planes[3 + j] };
            let cout = self.planes[4 + j];
            out.push(Stage {
                name: format!("block{}", j + 5),
                level,
                conv: ConvSpec {
                    name: conv.to_string(),
                    norm: Some(bn.to_string()),
                    kernel: RESAMPLE_KERNEL,
                    cin,
                    cout,
                    bias: false,
                    map: StageMap::Up(level),
                },
                concat_skip: Some(level),
                block: Some(BlockSpec { name: format!("block{}.0", j + 5), cin: cout + self.skip_channels(j), cout }),
                keeps_skip: false,
            });
        }
        out.push(Stage {
            name: "final".into(),
            level: 0,
            conv: ConvSpec {
                name: "final".into(),
                norm: None,
                kernel: 1,
                cin: self.planes[7],
                cout: self.out_channels,
                bias: true,
                map: StageMap::Pointwise,
            },
            concat_skip: None,
            block: None,
            keeps_skip: false,
        });
        out
    }
}

/// The modules of one [`Stage`].
#[derive(Module, Debug)]
pub struct BackboneStage {
    pub conv: SparseConv3d,
    pub norm: Option<SparseBatchNorm>,
    pub block: Option<BasicBlock>,
}

/// MinkUNet14D: one [`BackboneStage`] per entry of [`BackbonePlan::stages`].
#[derive(Module, Debug)]
pub struct MinkUNet14D {
    pub stages: Vec<BackboneStage>,
    #[module(skip)]
    plan: Vec<Stage>,
}

impl MinkUNet14D {
    /// Parameters under `{prefix}.` (GSNet: `backbone`).
    pub fn init(cfg: &BackboneConfig, prefix: &str, src: &mut ParamSource<'_>, device: &Device) -> Result<Self> {
        let plan = BackbonePlan::new(cfg).stages();
        let p = |n: &str| format!("{prefix}.{n}");
        let mut stages = Vec::with_capacity(plan.len());
        for s in &plan {
            let c = &s.conv;
            let conv = SparseConvConfig::new(c.cin, c.cout, c.kernel).with_bias(c.bias).init(&p(&c.name), src, device)?;
            let norm = c.norm.as_ref().map(|n| SparseBatchNorm::init(c.cout, &p(n), src, device)).transpose()?;
            let block = s.block.as_ref().map(|b| BasicBlock::init(b.cin, b.cout, &p(&b.name), src, device)).transpose()?;
            stages.push(BackboneStage { conv, norm, block });
        }
        Ok(Self { stages, plan })
    }

    /// All-ones input features `[V, 3]` → per-voxel features `[V, out_channels]`.
    pub fn forward(&self, x: Tensor<2>, g: &DeviceGeometry) -> Tensor<2> {
        debug_assert_eq!(g.level_sizes.len(), NUM_LEVELS);
        let mut skips: Vec<Option<Tensor<2>>> = vec![None; NUM_LEVELS];
        let mut h = x;
        for (s, m) in self.plan.iter().zip(&self.stages) {
            h = match s.conv.map {
                StageMap::Stem => m.conv.forward(h, &g.stem),
                StageMap::Down(i) => m.conv.forward(h, &g.down[i]),
                StageMap::Up(l) => m.conv.forward(h, &g.up[l]),
                StageMap::Pointwise => pointwise_sparse(&m.conv, h),
            };
            if let Some(n) = &m.norm {
                h = n.forward_relu_with(h, None, g.ops);
            }
            if let Some(skip) = s.concat_skip.and_then(|l| skips[l].clone()) {
                h = Tensor::cat(vec![h, skip], 1);
            }
            if let Some(b) = &m.block {
                h = b.forward(h, &g.sub[s.level]);
            }
            if s.keeps_skip {
                skips[s.level] = Some(h.clone());
            }
        }
        h
    }

    pub fn export(&self, prefix: &str, out: &mut StateDict) -> Result<()> {
        let p = |n: &str| format!("{prefix}.{n}");
        for (s, m) in self.plan.iter().zip(&self.stages) {
            m.conv.export(&p(&s.conv.name), out)?;
            if let (Some(name), Some(n)) = (&s.conv.norm, &m.norm) {
                n.export(&p(name), out)?;
            }
            if let (Some(spec), Some(b)) = (&s.block, &m.block) {
                b.export(&p(&spec.name), out)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stages_follow_the_layer_plan() {
        // SPEC §3 at full width: init 32, planes 32 64 128 256 256 128 96 96, out 256.
        let cfg = BackboneConfig::default();
        let stages = BackbonePlan::new(&cfg).stages();
        let names: Vec<&str> = stages.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["stem", "block1", "block2", "block3", "block4", "block5", "block6", "block7", "block8", "final"]);
        // Each stage takes the width the one before it gave, plus its skip.
        let mut width = INPUT_CHANNELS;
        let mut skips = [0usize; NUM_LEVELS];
        for s in &stages {
            assert_eq!(s.conv.cin, width, "{}", s.name);
            width = s.conv.cout + s.concat_skip.map_or(0, |l| skips[l]);
            if let Some(b) = &s.block {
                assert_eq!(b.cin, width, "{}", s.name);
                width = b.cout;
            }
            if s.keeps_skip {
                skips[s.level] = width;
            }
        }
        assert_eq!(width, cfg.out_channels);
        // The decoder comes back down the levels the encoder went up.
        let levels: Vec<usize> = stages.iter().map(|s| s.level).collect();
        assert_eq!(levels, [0, 1, 2, 3, 4, 3, 2, 1, 0, 0]);
    }
}
