use std::path::{Path, PathBuf};

/// Everything that can stop a training run or a data loader.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("config field `{field}`: {reason}")]
    Config { field: &'static str, reason: String },
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {reason}")]
    Format { path: PathBuf, reason: String },
    #[error("dataset: {0}")]
    Sim(#[from] multigrasp_sim::error::SimError),
    #[error("model: {0}")]
    Model(#[from] multigrasp_model::ModelError),
    #[error("geometry: {0}")]
    Geometry(#[from] multigrasp_geometry::GeometryError),
    #[error("no training frames: {0}")]
    NoData(String),
    #[error("optimiser state: {0}")]
    Optimizer(String),
}

impl TrainError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        TrainError::Io { path: path.to_path_buf(), source }
    }
    pub fn format(path: &Path, reason: impl Into<String>) -> Self {
        TrainError::Format { path: path.to_path_buf(), reason: reason.into() }
    }
}

pub type Result<T> = std::result::Result<T, TrainError>;
