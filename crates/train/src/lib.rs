//! Training of MultiGraspNet (SPEC §4) on the project's simulated dual-gripper dataset:
//! labelled, augmented samples with the refiner's per-seed targets ([`data`]), the loss
//! functions ([`loss`]), task gradients at the features in factored form ([`feature_grad`]), their balancing ([`balance`]) and PCGrad between the two grippers' tasks ([`pcgrad`]), one step's
//! forward and backward ([`step`]) and the loop with checkpoints and resumption
//! ([`trainer`]).

pub mod balance;
pub mod cli;
pub mod config;
pub mod data;
pub mod error;
pub mod feature_grad;
pub mod graspnet;
pub mod loss;
pub mod pcgrad;
pub mod step;
pub mod trainer;

pub use config::{LossWeights, Task, TrainConfig};
pub use error::{Result, TrainError};
pub use trainer::{RunOptions, TrainReport, train};

#[cfg(test)]
mod test_support {
    /// This crate's directory at test time. Cargo sets `CARGO_MANIFEST_DIR` when it runs a
    /// test; the compile-time value is the fallback, and goes stale when a shared target
    /// directory reuses a test binary built for another checkout.
    pub fn manifest_dir() -> std::path::PathBuf {
        std::env::var_os("CARGO_MANIFEST_DIR").map_or_else(|| env!("CARGO_MANIFEST_DIR").into(), Into::into)
    }
}
