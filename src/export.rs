//! Grasp export in the public evaluators' formats: graspnetAPI's `(N, 17)` float32 grasp
//! array and suctionnetAPI's `(N, 7)` suction array, as NumPy `.npy` files.

use std::io::Write;
use std::path::Path;

use multigrasp_geometry::grasp::{GRASPNET_ROW_LEN, ParallelGrasp, SUCTION_ROW_LEN, VacuumGrasp};

/// Encodes a row-major `(rows, cols)` little-endian float32 array as `.npy` (format 1.0).
pub fn npy_f32(rows: usize, cols: usize, data: &[f32]) -> Vec<u8> {
    let dict = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    // Magic (6) + version (2) + header length (2) + dict, padded with spaces and a newline
    // to a multiple of 64 bytes.
    let unpadded = 10 + dict.len() + 1;
    let pad = (64 - unpadded % 64) % 64;
    let header_len = dict.len() + pad + 1;
    let mut out = Vec::with_capacity(10 + header_len + data.len() * 4);
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header_len as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out.extend(std::iter::repeat_n(b' ', pad));
    out.push(b'\n');
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

pub fn graspnet_array(grasps: &[ParallelGrasp]) -> Vec<u8> {
    let data: Vec<f32> = grasps.iter().flat_map(|g| g.to_graspnet_row()).collect();
    npy_f32(grasps.len(), GRASPNET_ROW_LEN, &data)
}

pub fn suction_array(grasps: &[VacuumGrasp]) -> Vec<u8> {
    let data: Vec<f32> = grasps.iter().flat_map(|g| g.to_suction_row()).collect();
    npy_f32(grasps.len(), SUCTION_ROW_LEN, &data)
}

pub fn write(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut f = std::fs::File::create(path)?;
    f.write_all(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use multigrasp_geometry::io::read_npy;

    #[test]
    fn npy_header_is_aligned_and_readable() {
        let bytes = npy_f32(2, 3, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + header_len) % 64, 0);
        assert_eq!(bytes[10 + header_len - 1], b'\n');
        // The geometry crate's reader (used for clouds) reads the same layout back.
        let cloud = read_npy(&bytes).unwrap();
        assert_eq!(cloud.points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
    }
}
