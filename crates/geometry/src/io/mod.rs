//! Point-cloud files: PLY (ASCII, binary little/big endian), PCD (ascii, binary,
//! binary_compressed) and NumPy `.npy` reading; binary PLY writing for debugging.
//!
//! Readers keep only finite points (organised PCDs carry NaN for missing pixels) and say how
//! many they dropped.

mod npy;
mod pcd;
mod ply;

use std::path::Path;

use crate::Point;
use crate::error::{GeometryError, Result};

pub use npy::{NpyElement, decode_npy, decode_npy_f32, encode_npy, read_npy};
pub use pcd::read_pcd;
pub(crate) use pcd::{LZF_MAX_EXPANSION, lzf_decompress};
pub use ply::{read_ply, read_ply_mesh, write_ply};

/// A cloud read from a file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloudData {
    pub points: Vec<Point>,
    /// Per-point normals when the file has `nx ny nz` (PLY) or `normal_x …` (PCD) fields.
    pub normals: Option<Vec<Point>>,
    /// Points skipped because a coordinate was NaN or infinite.
    pub dropped_non_finite: usize,
}

impl PointCloudData {
    /// Builds from raw rows, keeping finite points (and their normals).
    pub(crate) fn from_raw(points: Vec<Point>, normals: Option<Vec<Point>>) -> Self {
        let finite = |p: &Point| p.iter().all(|c| c.is_finite());
        let keep: Vec<bool> = points.iter().map(finite).collect();
        let dropped = keep.iter().filter(|&&k| !k).count();
        if dropped == 0 {
            return Self { points, normals, dropped_non_finite: 0 };
        }
        let filter = |v: Vec<Point>| v.into_iter().zip(&keep).filter(|(_, k)| **k).map(|(p, _)| p).collect();
        Self { points: filter(points), normals: normals.map(filter), dropped_non_finite: dropped }
    }
}

/// Reads a cloud, choosing the format by extension (`.ply`, `.pcd`, `.npy`).
pub fn read_point_cloud(path: &Path) -> Result<PointCloudData> {
    let bytes = std::fs::read(path).map_err(|e| io_error(path, e))?;
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("ply") => read_ply(&bytes),
        Some("pcd") => read_pcd(&bytes),
        Some("npy") => read_npy(&bytes),
        _ => Err(GeometryError::Parse { format: "point cloud", reason: format!("unknown extension of {}", path.display()) }),
    }
}

/// Writes a binary little-endian PLY file.
pub fn write_ply_file(path: &Path, points: &[Point], normals: Option<&[Point]>) -> Result<()> {
    let bytes = write_ply(points, normals)?;
    std::fs::write(path, bytes).map_err(|e| io_error(path, e))
}

fn io_error(path: &Path, e: std::io::Error) -> GeometryError {
    GeometryError::Io { path: path.display().to_string(), message: e.to_string() }
}

/// Scalar types shared by PLY and PCD.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl Scalar {
    pub(crate) fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::I64 | Scalar::U64 | Scalar::F64 => 8,
        }
    }

    /// Decodes one value from exactly `size()` bytes.
    pub(crate) fn decode(self, b: &[u8], little: bool) -> f64 {
        macro_rules! num {
            ($t:ty) => {{
                let mut a = [0u8; std::mem::size_of::<$t>()];
                a.copy_from_slice(&b[..std::mem::size_of::<$t>()]);
                (if little { <$t>::from_le_bytes(a) } else { <$t>::from_be_bytes(a) }) as f64
            }};
        }
        match self {
            Scalar::I8 => num!(i8),
            Scalar::U8 => num!(u8),
            Scalar::I16 => num!(i16),
            Scalar::U16 => num!(u16),
            Scalar::I32 => num!(i32),
            Scalar::U32 => num!(u32),
            Scalar::I64 => num!(i64),
            Scalar::U64 => num!(u64),
            Scalar::F32 => num!(f32),
            Scalar::F64 => num!(f64),
        }
    }
}

/// A forward-only reader over bytes with typed errors.
pub(crate) struct Cursor<'a> {
    bytes: &'a [u8],
    pos: usize,
    format: &'static str,
}

impl<'a> Cursor<'a> {
    pub(crate) fn new(bytes: &'a [u8], format: &'static str) -> Self {
        Self { bytes, pos: 0, format }
    }

    pub(crate) fn error(&self, reason: impl Into<String>) -> GeometryError {
        GeometryError::Parse { format: self.format, reason: reason.into() }
    }

    /// The next `\n`-terminated line (without `\r\n`), as UTF-8.
    pub(crate) fn line(&mut self) -> Result<&'a str> {
        let rest = &self.bytes[self.pos..];
        if rest.is_empty() {
            return Err(self.error("unexpected end of header"));
        }
        let end = rest.iter().position(|&b| b == b'\n').unwrap_or(rest.len());
        self.pos += (end + 1).min(rest.len());
        let line = std::str::from_utf8(&rest[..end]).map_err(|_| self.error("header is not UTF-8"))?;
        Ok(line.trim_end_matches('\r'))
    }

    pub(crate) fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.bytes.len()).ok_or_else(|| self.error("unexpected end of data"))?;
        let out = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(out)
    }

    pub(crate) fn rest(&self) -> &'a [u8] {
        &self.bytes[self.pos..]
    }
}

/// Reserves room for `n` elements of `elem_bytes` each only when the input can hold them, so a
/// lying header cannot make a reader allocate gigabytes.
pub(crate) fn bounded_capacity(n: usize, elem_bytes: usize, available: usize) -> usize {
    n.min(available / elem_bytes.max(1))
}
