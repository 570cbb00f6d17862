//! Training of MultiGraspNet (SPEC §4) on the project's simulated dual-gripper dataset:
//! labelled, augmented samples with the refiner's per-seed targets ([`data`]), the loss
//! functions ([`loss`]), task-gradient balancing ([`balance`]) and PCGrad between the two grippers' tasks ([`pcgrad`]), one step's
//! forward and backward ([`step`]) and the loop with checkpoints and resumption
//! ([`trainer`]).

pub mod balance;
pub mod cli;
pub mod config;
pub mod data;
pub mod error;
pub mod graspnet;
pub mod loss;
pub mod pcgrad;
pub mod step;
pub mod trainer;

pub use config::{LossWeights, Task, TrainConfig};
pub use error::{Result, TrainError};
pub use trainer::{RunOptions, TrainReport, train};
