//! Parallel-jaw refiner of GSNet (SPEC §3): ViewNet (`rotation`), cylinder crop
//! (`crop`) and the score/width head over angle × depth bins (`swad`).
//!
//! Head choice: GSNet's SWAD head (score and width regressed for every one of 12 angles ×
//! 4 depths, argmax at inference) rather than EconomicGrasp's angle/depth/score classes. It is
//! the head the published state-dict names and the ≈15.35 M parameter figure refer to, so
//! GSNet checkpoints import unchanged; its labels (per-bin score and width) are the ones
//! graspnetAPI's grasp annotations give directly, and decoding is a single argmax.

use burn::module::Module;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use crate::config::{CROP_MLP_WIDTH, GROUP_XYZ_CHANNELS, MultiGraspNetConfig};
use crate::error::Result;
use crate::model::group_input;
use crate::sparse::{BackboneOps, Pointwise, SparseBatchNorm, indices};
use crate::state::{ParamSource, StateDict};

/// ViewNet / GSNet `ApproachNet`: conv C→C, ReLU (the residual features), conv C→views.
#[derive(Module, Debug)]
pub struct ApproachNet {
    pub conv1: Pointwise,
    pub conv2: Pointwise,
}

impl ApproachNet {
    pub fn init(c: usize, views: usize, src: &mut ParamSource<'_>, device: &Device) -> Result<Self> {
        Ok(Self {
            conv1: Pointwise::init(c, c, true, 1, "rotation.conv1", src, device)?,
            conv2: Pointwise::init(c, views, true, 1, "rotation.conv2", src, device)?,
        })
    }

    /// Seed features `[S, C]` → (view scores `[S, views]`, residual features `[S, C]`).
    pub fn forward(&self, x: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let res = relu(self.conv1.forward(x));
        (self.conv2.forward(res.clone()), res)
    }

    pub fn export(&self, out: &mut StateDict) -> Result<()> {
        self.conv1.export("rotation.conv1", out)?;
        self.conv2.export("rotation.conv2", out)
    }
}

/// One pointnet2 `Conv2d(1×1, bias=False)` + `BatchNorm2d` + ReLU layer.
#[derive(Module, Debug)]
pub struct MlpLayer {
    pub conv: Pointwise,
    pub bn: SparseBatchNorm,
}

impl MlpLayer {
    fn init(cin: usize, cout: usize, prefix: &str, src: &mut ParamSource<'_>, device: &Device) -> Result<Self> {
        Ok(Self {
            conv: Pointwise::init(cin, cout, false, 2, &format!("{prefix}.conv"), src, device)?,
            bn: SparseBatchNorm::init(cout, &format!("{prefix}.bn"), src, device)?,
        })
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        relu(self.bn.forward(self.conv.forward(x)))
    }

    /// [`Self::forward`] from the layer's pre-activation, the norm and ReLU as `ops` says.
    fn activate(&self, pre: Tensor<2>, ops: BackboneOps) -> Tensor<2> {
        self.bn.forward_relu_with(pre, None, ops)
    }

    fn export(&self, prefix: &str, out: &mut StateDict) -> Result<()> {
        self.conv.export(&format!("{prefix}.conv"), out)?;
        self.bn.export(&format!("{prefix}.bn"), out)
    }
}

/// GSNet `CloudCrop`'s SharedMLP `[3 + C, 256, 256]` followed by a max over the samples.
#[derive(Module, Debug)]
pub struct CloudCrop {
    pub layer0: MlpLayer,
    pub layer1: MlpLayer,
    pub num_samples: usize,
}

impl CloudCrop {
    pub fn init(c: usize, num_samples: usize, src: &mut ParamSource<'_>, device: &Device) -> Result<Self> {
        Ok(Self {
            layer0: MlpLayer::init(GROUP_XYZ_CHANNELS + c, CROP_MLP_WIDTH, "crop.mlps.layer0", src, device)?,
            layer1: MlpLayer::init(CROP_MLP_WIDTH, CROP_MLP_WIDTH, "crop.mlps.layer1", src, device)?,
            num_samples,
        })
    }

    /// Grouped `[S·samples, 3 + C]` (normalised local xyz first) → `[S, 256]`.
    pub fn forward(&self, grouped: Tensor<2>) -> Tensor<2> {
        self.max_pool(self.layer1.forward(self.layer0.forward(grouped)))
    }

    /// [`Self::forward`] of the grouped input [`group_input`] makes of `seed_features`
    /// `[S, C]`, `local_xyz` `[S·samples, 3]` and `members` (each sample's seed), for
    /// training. With [`BackboneOps::Fast`] the first layer is split by linearity,
    /// `[xyz, f]·W = xyz·W_xyz + (f·W_f)[seed]` (the fast inference path's form: `f·W_f` once
    /// per seed instead of once per sample), and the norms and ReLUs are the fused fast
    /// operations; [`BackboneOps::Composed`] runs [`Self::forward`] on the grouped rows.
    pub fn forward_seeds(&self, seed_features: Tensor<2>, local_xyz: Tensor<2>, members: &[u32], ops: BackboneOps) -> Tensor<2> {
        let device = seed_features.device();
        if ops == BackboneOps::Composed {
            return self.forward(group_input(seed_features, local_xyz, members, &device));
        }
        let conv = &self.layer0.conv;
        let w = conv.weight.val();
        let [_, cols] = w.dims();
        let w_xyz = w.clone().narrow(1, 0, GROUP_XYZ_CHANNELS).transpose();
        let w_f = w.narrow(1, GROUP_XYZ_CHANNELS, cols - GROUP_XYZ_CHANNELS).transpose();
        let mut pre = local_xyz.matmul(w_xyz) + seed_features.matmul(w_f).select(0, indices(members, &device));
        if let Some(b) = &conv.bias {
            pre = pre + b.val().unsqueeze::<2>();
        }
        let h = self.layer0.activate(pre, ops);
        let h = self.layer1.activate(self.layer1.conv.forward(h), ops);
        self.max_pool(h)
    }

    /// The max over each seed's samples: `[S·samples, c]` → `[S, c]`.
    fn max_pool(&self, h: Tensor<2>) -> Tensor<2> {
        let [rows, c] = h.dims();
        let seeds = rows / self.num_samples;
        h.reshape([seeds, self.num_samples, c]).max_dim(1).reshape([seeds, c])
    }

    pub fn export(&self, out: &mut StateDict) -> Result<()> {
        self.layer0.export("crop.mlps.layer0", out)?;
        self.layer1.export("crop.mlps.layer1", out)
    }
}

/// GSNet `SWADNet`: conv 256→256, ReLU, conv 256→2·A·D. Output channel
/// `t·A·D + a·D + d` is (score, width)[t] of angle `a`, depth `d`.
#[derive(Module, Debug)]
pub struct SwadNet {
    pub conv1: Pointwise,
    pub conv_swad: Pointwise,
}

impl SwadNet {
    pub fn init(outputs: usize, src: &mut ParamSource<'_>, device: &Device) -> Result<Self> {
        Ok(Self {
            conv1: Pointwise::init(CROP_MLP_WIDTH, CROP_MLP_WIDTH, true, 1, "swad.conv1", src, device)?,
            conv_swad: Pointwise::init(CROP_MLP_WIDTH, outputs, true, 1, "swad.conv_swad", src, device)?,
        })
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.conv_swad.forward(relu(self.conv1.forward(x)))
    }

    pub fn export(&self, out: &mut StateDict) -> Result<()> {
        self.conv1.export("swad.conv1", out)?;
        self.conv_swad.export("swad.conv_swad", out)
    }
}

/// The learned part of the parallel refiner.
#[derive(Module, Debug)]
pub struct ParallelRefiner {
    pub rotation: ApproachNet,
    pub crop: CloudCrop,
    pub swad: SwadNet,
}

impl ParallelRefiner {
    pub fn init(cfg: &MultiGraspNetConfig, src: &mut ParamSource<'_>, device: &Device) -> Result<Self> {
        let c = cfg.backbone.out_channels;
        Ok(Self {
            rotation: ApproachNet::init(c, cfg.parallel.num_views, src, device)?,
            crop: CloudCrop::init(c, cfg.parallel.cylinder.num_samples, src, device)?,
            swad: SwadNet::init(cfg.swad_outputs(), src, device)?,
        })
    }

    pub fn export(&self, out: &mut StateDict) -> Result<()> {
        self.rotation.export(out)?;
        self.crop.export(out)?;
        self.swad.export(out)
    }
}
