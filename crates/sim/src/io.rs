//! File formats of the dataset: 8/16-bit grey PNG, .npy arrays and .npz archives, JSON, PLY
//! meshes.
use crate::error::{Result, SimError};
use crate::mesh::Mesh;
use multigrasp_geometry::io::{NpyElement, decode_npy, encode_npy};
use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::Path;

fn create(path: &Path) -> Result<BufWriter<File>> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| SimError::io(dir, e))?;
    }
    File::create(path).map(BufWriter::new).map_err(|e| SimError::io(path, e))
}

/// Writes a grey PNG: 16-bit big-endian when `data16` is given, else 8-bit.
fn write_png(path: &Path, width: u32, height: u32, bytes: &[u8], depth: png::BitDepth) -> Result<()> {
    let w = create(path)?;
    let mut enc = png::Encoder::new(w, width, height);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(depth);
    enc.set_compression(png::Compression::Fast);
    let fmt = |e: png::EncodingError| SimError::format(path, e.to_string());
    let mut writer = enc.write_header().map_err(fmt)?;
    writer.write_image_data(bytes).map_err(fmt)?;
    writer.finish().map_err(fmt)
}

pub fn write_png_u16(path: &Path, width: u32, height: u32, data: &[u16]) -> Result<()> {
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_be_bytes()).collect();
    write_png(path, width, height, &bytes, png::BitDepth::Sixteen)
}

pub fn write_png_u8(path: &Path, width: u32, height: u32, data: &[u8]) -> Result<()> {
    write_png(path, width, height, data, png::BitDepth::Eight)
}

/// Most output bytes one byte of zlib-compressed image data can stand for (deflate's best
/// ratio is about 1032:1).
const MAX_DEFLATE_RATIO: usize = 1032;
/// Largest decoded image accepted, bytes: a 4096 × 4096 16-bit depth image is 32 MiB.
pub const MAX_PNG_BYTES: usize = 64 << 20;

/// Reads a grey PNG as (width, height, samples widened to u16).
pub fn read_png_grey(path: &Path) -> Result<(u32, u32, Vec<u16>)> {
    let bytes = std::fs::read(path).map_err(|e| SimError::io(path, e))?;
    decode_png_grey(&bytes).map_err(|reason| SimError::format(path, reason))
}

/// Decodes a grey PNG held in memory as (width, height, samples widened to u16); the error
/// says why. The image size in the header is checked against [`MAX_PNG_BYTES`] and against
/// what the file's bytes can decompress to before the image buffer is allocated.
pub fn decode_png_grey(bytes: &[u8]) -> std::result::Result<(u32, u32, Vec<u16>), String> {
    let fmt = |e: png::DecodingError| e.to_string();
    let limits = png::Limits { bytes: MAX_PNG_BYTES };
    let mut reader = png::Decoder::new_with_limits(std::io::Cursor::new(bytes), limits).read_info().map_err(fmt)?;
    let size = reader.output_buffer_size().ok_or("image too large")?;
    if size > MAX_PNG_BYTES || size > bytes.len().saturating_mul(MAX_DEFLATE_RATIO) {
        let info = reader.info();
        return Err(format!("a {}x{} image is more than {} bytes of PNG can hold", info.width, info.height, bytes.len()));
    }
    let mut buf = vec![0u8; size];
    let info = reader.next_frame(&mut buf).map_err(fmt)?;
    if info.color_type != png::ColorType::Grayscale {
        return Err(format!("expected a grey image, found {:?}", info.color_type));
    }
    let data = match info.bit_depth {
        png::BitDepth::Sixteen => buf[..info.buffer_size()].chunks_exact(2).map(|c| u16::from_be_bytes([c[0], c[1]])).collect(),
        png::BitDepth::Eight => buf[..info.buffer_size()].iter().map(|&b| u16::from(b)).collect(),
        d => return Err(format!("unsupported bit depth {d:?}")),
    };
    Ok((info.width, info.height, data))
}

/// Writes a C-order .npy array (`multigrasp_geometry::io::encode_npy`).
pub fn write_npy<T: NpyElement>(path: &Path, shape: &[u64], data: &[T]) -> Result<()> {
    let bytes = encode_npy(shape, data).map_err(|e| SimError::format(path, e.to_string()))?;
    let mut w = create(path)?;
    w.write_all(&bytes).and_then(|()| w.flush()).map_err(|e| SimError::io(path, e))
}

/// Reads a .npy array of `T` with its shape.
pub fn read_npy<T: NpyElement>(path: &Path) -> Result<(Vec<u64>, Vec<T>)> {
    let bytes = std::fs::read(path).map_err(|e| SimError::io(path, e))?;
    decode_npy(&bytes).map_err(|e| SimError::format(path, e.to_string()))
}

/// The largest array member of an `.npz` this reader inflates, bytes (a wide object's label
/// arrays are ≈ 75 MB at most).
const MAX_NPZ_MEMBER_BYTES: u64 = 1 << 30;

/// An `.npz` archive being written (numpy's zip of `.npy` members, deflated as
/// `np.savez_compressed` does); `finish` writes it through a temporary file and a rename.
pub struct NpzWriter {
    path: std::path::PathBuf,
    zip: zip::ZipWriter<BufWriter<File>>,
}

impl NpzWriter {
    pub fn create(path: &Path) -> Result<Self> {
        let tmp = path.with_extension("npz.tmp");
        Ok(NpzWriter { path: path.to_path_buf(), zip: zip::ZipWriter::new(create(&tmp)?) })
    }

    /// Adds array `name` (read back by numpy as `np.load(path)[name]`).
    pub fn add<T: NpyElement>(&mut self, name: &str, shape: &[u64], data: &[T]) -> Result<()> {
        let bytes = encode_npy(shape, data).map_err(|e| SimError::format(&self.path, e.to_string()))?;
        // Level 1: about 120 MB/s at 5.6x on label arrays, against 43 MB/s at 6.2x for level 6.
        let options = zip::write::FileOptions::default()
            .compression_method(zip::CompressionMethod::Deflated)
            .compression_level(Some(1))
            .large_file(bytes.len() as u64 >= u64::from(u32::MAX));
        let zip_err = |e: zip::result::ZipError| SimError::format(&self.path, e.to_string());
        self.zip.start_file(format!("{name}.npy"), options).map_err(zip_err)?;
        self.zip.write_all(&bytes).map_err(|e| SimError::io(&self.path, e))
    }

    pub fn finish(mut self) -> Result<()> {
        let mut w = self.zip.finish().map_err(|e| SimError::format(&self.path, e.to_string()))?;
        w.flush().map_err(|e| SimError::io(&self.path, e))?;
        drop(w);
        std::fs::rename(self.path.with_extension("npz.tmp"), &self.path).map_err(|e| SimError::io(&self.path, e))
    }
}

/// An `.npz` archive being read, member by member.
pub struct NpzReader {
    path: std::path::PathBuf,
    zip: zip::ZipArchive<BufReader<File>>,
}

impl NpzReader {
    pub fn open(path: &Path) -> Result<Self> {
        let f = File::open(path).map_err(|e| SimError::io(path, e))?;
        let zip = zip::ZipArchive::new(BufReader::new(f)).map_err(|e| SimError::format(path, format!("not an .npz archive: {e}")))?;
        Ok(NpzReader { path: path.to_path_buf(), zip })
    }

    /// Array `name` of `T` with its shape.
    pub fn read<T: NpyElement>(&mut self, name: &str) -> Result<(Vec<u64>, Vec<T>)> {
        use std::io::Read;
        let path = &self.path;
        let bad = |reason: String| SimError::format(path, format!("array `{name}`: {reason}"));
        let member = self.zip.by_name(&format!("{name}.npy")).map_err(|e| bad(e.to_string()))?;
        let size = member.size();
        if size > MAX_NPZ_MEMBER_BYTES {
            return Err(bad(format!("{size} bytes unpacked, more than this reader takes")));
        }
        let mut bytes = Vec::with_capacity(size as usize);
        member.take(size).read_to_end(&mut bytes).map_err(|e| bad(e.to_string()))?;
        decode_npy(&bytes).map_err(|e| bad(e.to_string()))
    }
}

pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut w = create(path)?;
    serde_json::to_writer_pretty(&mut w, value).map_err(|e| SimError::format(path, e.to_string()))?;
    w.flush().map_err(|e| SimError::io(path, e))
}

/// Writes JSON through a temporary file and a rename, so a reader never sees half a file
/// (the scene's JSON doubles as its "finished" marker).
pub fn write_json_atomic<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let tmp = path.with_extension("json.tmp");
    write_json(&tmp, value)?;
    std::fs::rename(&tmp, path).map_err(|e| SimError::io(path, e))
}

pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let f = File::open(path).map_err(|e| SimError::io(path, e))?;
    serde_json::from_reader(BufReader::new(f)).map_err(|e| SimError::format(path, e.to_string()))
}

/// ASCII PLY of a triangle mesh (metres).
pub(crate) fn write_ply(path: &Path, mesh: &Mesh) -> Result<()> {
    let mut w = create(path)?;
    let io = |e| SimError::io(path, e);
    writeln!(w, "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z", mesh.vertices.len())
        .map_err(io)?;
    writeln!(w, "element face {}\nproperty list uchar int vertex_indices\nend_header", mesh.triangles.len()).map_err(io)?;
    for v in &mesh.vertices {
        writeln!(w, "{} {} {}", v.x, v.y, v.z).map_err(io)?;
    }
    for t in &mesh.triangles {
        writeln!(w, "3 {} {} {}", t[0], t[1], t[2]).map_err(io)?;
    }
    w.flush().map_err(io)
}

/// numpy `packbits` (big bit order) of a bool array along its last axis of length `n`.
pub fn packbits(bits: &[bool], n: usize) -> Vec<u8> {
    let bytes_per_row = n.div_ceil(8);
    let mut out = vec![0u8; bits.len() / n.max(1) * bytes_per_row];
    for (row, chunk) in bits.chunks(n.max(1)).enumerate() {
        for (k, &b) in chunk.iter().enumerate() {
            if b {
                out[row * bytes_per_row + k / 8] |= 0x80 >> (k % 8);
            }
        }
    }
    out
}

/// The inverse of [`packbits`]: rows of `n` bits, `None` unless `bytes` holds whole rows (a
/// truncated label file read past its last row).
pub fn unpackbits(bytes: &[u8], n: usize) -> Option<Vec<bool>> {
    let bytes_per_row = n.div_ceil(8);
    if bytes_per_row == 0 {
        return bytes.is_empty().then(Vec::new);
    }
    if !bytes.len().is_multiple_of(bytes_per_row) {
        return None;
    }
    Some(bytes.chunks_exact(bytes_per_row).flat_map(|row| (0..n).map(move |k| row[k / 8] & (0x80 >> (k % 8)) != 0)).collect())
}
