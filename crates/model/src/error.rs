//! Errors of the model crate.

use multigrasp_geometry::GeometryError;

/// Everything that can go wrong building, loading or running MultiGraspNet.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The configuration is inconsistent (which field and why).
    #[error("invalid model configuration: {field}: {reason}")]
    InvalidConfig { field: &'static str, reason: String },
    /// An input frame cannot be processed (which frame and why).
    #[error("invalid input frame {frame}: {reason}")]
    InvalidInput { frame: usize, reason: String },
    /// A geometry kernel (voxelisation, kernel maps) rejected the input.
    #[error("geometry: {0}")]
    Geometry(#[from] GeometryError),
    /// A parameter is missing from a checkpoint or state dict.
    #[error("missing parameter `{0}`")]
    MissingParameter(String),
    /// A parameter has the wrong shape.
    #[error("parameter `{name}` has shape {found:?}, expected {expected:?}")]
    ShapeMismatch { name: String, expected: Vec<usize>, found: Vec<usize> },
    /// A checkpoint file or manifest is malformed.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// The weights do not match the manifest's checksum.
    #[error("checkpoint checksum mismatch: manifest says {expected}, weights hash to {found}")]
    ChecksumMismatch { expected: String, found: String },
    /// Reading or writing a file failed.
    #[error("i/o on {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// A tensor could not be read back from the device.
    #[error("tensor readback: {0}")]
    Tensor(String),
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, ModelError>;
