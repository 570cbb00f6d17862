//! The burn backends the model's modules run on: burn's CPU backend (`flex`) in every build, a
//! wgpu device (a GPU, or Mesa's software Vulkan, lavapipe) in builds with the `wgpu` feature.

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::error::Result;

/// A burn backend, by name (configs and `--backend` flags).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BurnBackend {
    /// burn's pure-Rust CPU backend; the trainer's fast operations run here.
    #[default]
    Cpu,
    /// wgpu's default adapter (a high-power GPU first; `CUBECL_WGPU_DEFAULT_DEVICE=Cpu` picks
    /// a CPU adapter such as lavapipe).
    Wgpu,
}

impl BurnBackend {
    /// Its device (without autodiff), or why this build cannot run it.
    pub fn device(self) -> Result<Device> {
        match self {
            BurnBackend::Cpu => Ok(Device::flex()),
            BurnBackend::Wgpu => wgpu_device(),
        }
    }

    /// Whether this build has the backend.
    pub fn available(self) -> bool {
        self.device().is_ok()
    }
}

#[cfg(feature = "wgpu")]
fn wgpu_device() -> Result<Device> {
    Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice))
}

#[cfg(not(feature = "wgpu"))]
fn wgpu_device() -> Result<Device> {
    Err(crate::error::ModelError::InvalidConfig {
        field: "backend",
        reason: "this build has no wgpu backend (build with `--features wgpu`)".into(),
    })
}
