//! Typed errors of the geometry kernels. Every fallible entry point returns [`GeometryError`];
//! no kernel panics on bad input.

use thiserror::Error;

/// Everything that can go wrong in a geometry kernel, with enough context to say which
/// argument was wrong and why.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum GeometryError {
    /// The input cloud (or another required collection) holds no element.
    #[error("{what} is empty")]
    Empty { what: &'static str },

    /// A point holds a NaN or infinite coordinate.
    #[error("{what}: point {index} has a non-finite coordinate")]
    NonFinitePoint { what: &'static str, index: usize },

    /// A scalar parameter is out of its valid range (zero voxel size, negative radius, ...).
    #[error("invalid parameter `{name}` = {value}: {reason}")]
    InvalidParameter { name: &'static str, value: f64, reason: &'static str },

    /// A count or size parameter is out of its valid range.
    #[error("invalid parameter `{name}` = {value}: {reason}")]
    InvalidCount { name: &'static str, value: usize, reason: &'static str },

    /// Two inputs that must agree in length do not.
    #[error("length mismatch: {what} has {actual} elements, expected {expected}")]
    LengthMismatch { what: &'static str, expected: usize, actual: usize },

    /// An index refers past the end of the cloud it indexes.
    #[error("{what}: index {index} out of range for {len} points")]
    IndexOutOfRange { what: &'static str, index: usize, len: usize },

    /// A voxel coordinate does not fit the packed coordinate key (see `voxel::COORD_LIMIT`).
    #[error("voxel coordinate {coord:?} of point {index} is outside the supported range ±{limit}")]
    CoordinateOutOfRange { index: usize, coord: [i64; 3], limit: i64 },

    /// A batch index does not fit the packed coordinate key.
    #[error("batch index {batch} exceeds the supported maximum {max}")]
    BatchOutOfRange { batch: usize, max: usize },

    /// A coordinate set was asked for at a tensor stride it does not have.
    #[error("tensor stride {stride} is not valid here: {reason}")]
    InvalidStride { stride: u32, reason: &'static str },

    /// A point-cloud file could not be parsed.
    #[error("{format} parse error: {reason}")]
    Parse { format: &'static str, reason: String },

    /// A file's header claims more elements than the bytes after it can hold: refused
    /// before anything of the claimed size is allocated or read.
    #[error("{format} parse error: {what} claims {count}, which needs at least {needed} bytes, but {available} follow the header")]
    CountExceedsData { format: &'static str, what: String, count: u64, needed: u128, available: usize },

    /// A picture or file could not be encoded.
    #[error("{format} encode error: {reason}")]
    Encode { format: &'static str, reason: String },

    /// An I/O error while reading or writing a file.
    #[error("I/O error on {path}: {message}")]
    Io { path: String, message: String },
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, GeometryError>;

/// Checks that every point is finite; the first offending index is reported.
pub(crate) fn check_finite(points: &[[f32; 3]], what: &'static str) -> Result<()> {
    match points.iter().position(|p| !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite())) {
        Some(index) => Err(GeometryError::NonFinitePoint { what, index }),
        None => Ok(()),
    }
}

/// Checks that a cloud is non-empty and finite.
pub(crate) fn check_cloud(points: &[[f32; 3]], what: &'static str) -> Result<()> {
    if points.is_empty() {
        return Err(GeometryError::Empty { what });
    }
    check_finite(points, what)
}

/// Checks that a length/radius-like parameter is finite and strictly positive.
pub(crate) fn check_positive(name: &'static str, value: f64) -> Result<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(GeometryError::InvalidParameter { name, value, reason: "must be finite and > 0" })
    }
}
