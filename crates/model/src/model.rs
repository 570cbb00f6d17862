//! MultiGraspNet as a burn module: the trainable definition of the network.

use burn::module::Module;
use burn::tensor::{Device, Tensor};

use crate::backbone::{DeviceGeometry, MinkUNet14D};
use crate::config::{GROUP_XYZ_CHANNELS, INPUT_CHANNELS, MultiGraspNetConfig};
use crate::error::Result;
use crate::geometry::PreparedBatch;
use crate::heads::PointHeads;
use crate::mat::Mat;
use crate::parallel_refiner::ParallelRefiner;
use crate::pipeline::{Groups, NetStages};
use crate::sparse::{BackboneOps, indices, matrix, to_vec};
use crate::state::{ParamSource, StateDict};

/// Backbone, per-point heads and parallel refiner, with GSNet's parameter names.
#[derive(Module, Debug)]
pub struct MultiGraspNet {
    pub backbone: MinkUNet14D,
    pub heads: PointHeads,
    pub refiner: ParallelRefiner,
}

impl MultiGraspNet {
    /// Builds the network with parameters from `src` (random or a state dict).
    pub fn init(cfg: &MultiGraspNetConfig, src: &mut ParamSource<'_>, device: &Device) -> Result<Self> {
        cfg.validate()?;
        Ok(Self {
            backbone: MinkUNet14D::init(&cfg.backbone, "backbone", src, device)?,
            heads: PointHeads::init(cfg.backbone.out_channels, src, device)?,
            refiner: ParallelRefiner::init(cfg, src, device)?,
        })
    }

    /// Seeded random initialisation.
    pub fn random(cfg: &MultiGraspNetConfig, seed: u64, device: &Device) -> Result<Self> {
        Self::init(cfg, &mut ParamSource::random(seed), device)
    }

    /// Loads from a state dict in GSNet naming.
    pub fn from_state(cfg: &MultiGraspNetConfig, state: &StateDict, device: &Device) -> Result<Self> {
        Self::init(cfg, &mut ParamSource::state(state), device)
    }

    /// All parameters and batch-norm statistics in GSNet naming and PyTorch shapes.
    pub fn state_dict(&self) -> Result<StateDict> {
        let mut out = StateDict::new();
        self.backbone.export("backbone", &mut out)?;
        self.heads.export(&mut out)?;
        self.refiner.export(&mut out)?;
        Ok(out)
    }

    /// Per-voxel features of a prepared batch, on `device`, with the composed (reference)
    /// sparse convolutions.
    pub fn backbone_forward(&self, batch: &PreparedBatch, device: &Device) -> Tensor<2> {
        self.backbone_forward_with(batch, device, BackboneOps::Composed)
    }

    /// [`Self::backbone_forward`] with the sparse convolutions `ops` says.
    pub fn backbone_forward_with(&self, batch: &PreparedBatch, device: &Device, ops: BackboneOps) -> Tensor<2> {
        let g = DeviceGeometry::new(&batch.geometry, device, ops);
        let v = batch.geometry.level_sizes[0];
        let x = Tensor::<2>::ones([v, INPUT_CHANNELS], device);
        self.backbone.forward(x, &g)
    }
}

/// CloudCrop's grouped input `[xyz | seed_features[members]]`, differentiable in the features.
pub fn group_input(seed_features: Tensor<2>, local_xyz: Tensor<2>, members: &[u32], device: &Device) -> Tensor<2> {
    let gathered = seed_features.select(0, indices(members, device));
    Tensor::cat(vec![local_xyz, gathered], 1)
}

/// Runs the burn module through the shared pipeline on a device.
pub struct BurnStages<'a> {
    pub model: &'a MultiGraspNet,
    pub device: Device,
}

fn to_mat(t: Tensor<2>) -> Result<Mat> {
    let [r, c] = t.dims();
    Ok(Mat::from_vec(r, c, to_vec(t)?))
}

impl BurnStages<'_> {
    fn upload(&self, m: &Mat) -> Tensor<2> {
        matrix(m.data.clone(), m.rows, m.cols, &self.device)
    }
}

impl NetStages for BurnStages<'_> {
    fn backbone(&self, batch: &PreparedBatch) -> Result<Mat> {
        to_mat(self.model.backbone_forward(batch, &self.device))
    }

    fn point_heads(&self, features: &Mat) -> Result<(Mat, Mat)> {
        let (g, s) = self.model.heads.forward(self.upload(features));
        Ok((to_mat(g)?, to_mat(s)?))
    }

    fn approach(&self, seed_features: &Mat) -> Result<(Mat, Mat)> {
        let (v, r) = self.model.refiner.rotation.forward(self.upload(seed_features));
        Ok((to_mat(v)?, to_mat(r)?))
    }

    fn crop_swad(&self, groups: &Groups) -> Result<Mat> {
        let r = &self.model.refiner;
        let feats = self.upload(&groups.seed_features);
        let xyz: Vec<f32> = groups.local_xyz.iter().flatten().copied().collect();
        let xyz = matrix(xyz, groups.local_xyz.len(), GROUP_XYZ_CHANNELS, &self.device);
        to_mat(r.swad.forward(r.crop.forward(group_input(feats, xyz, &groups.members, &self.device))))
    }
}
