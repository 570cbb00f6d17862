//! Error type of the simulated world.
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("invalid configuration: {field}: {reason}")]
    InvalidConfig { field: &'static str, reason: String },
    #[error("object {0} is not in the library")]
    UnknownObject(u32),
    #[error("scene has no object instance {0}")]
    UnknownInstance(usize),
    #[error("mesh of object {name} is degenerate: {reason}")]
    DegenerateMesh { name: String, reason: String },
    #[error("I/O error at {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("file {path} is malformed: {reason}")]
    Format { path: PathBuf, reason: String },
    #[error("prediction row {row} of {path}: {reason}")]
    Prediction { path: PathBuf, row: usize, reason: String },
}

pub type Result<T> = std::result::Result<T, SimError>;

impl SimError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        SimError::Io { path: path.into(), source }
    }
    pub(crate) fn format(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        SimError::Format { path: path.into(), reason: reason.into() }
    }
}
