//! NumPy `.npy` reading: float32/float64 arrays of shape `(…, 3)` (C order) or `(N, 3)`
//! (Fortran order), as GraspNet tools and `np.save(points)` write them.

use super::{Cursor, PointCloudData};
use crate::error::Result;

const FORMAT: &str = "NPY";
const MAGIC: &[u8] = b"\x93NUMPY";

/// Reads an `.npy` point array.
pub fn read_npy(bytes: &[u8]) -> Result<PointCloudData> {
    let mut cur = Cursor::new(bytes, FORMAT);
    if cur.take(MAGIC.len())? != MAGIC {
        return Err(cur.error("missing \\x93NUMPY magic"));
    }
    let version = cur.take(2)?;
    let header_len = match version[0] {
        1 => {
            let b = cur.take(2)?;
            u16::from_le_bytes([b[0], b[1]]) as usize
        }
        2 | 3 => {
            let b = cur.take(4)?;
            u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize
        }
        v => return Err(cur.error(format!("unsupported version {v}"))),
    };
    let header = std::str::from_utf8(cur.take(header_len)?).map_err(|_| cur.error("header is not UTF-8"))?;
    let descr = dict_value(header, "descr").ok_or_else(|| cur.error("no descr"))?;
    let descr = descr.trim_matches(|c| c == '\'' || c == '"');
    let (little, size) = match descr {
        "<f4" | "=f4" => (true, 4),
        "<f8" | "=f8" => (true, 8),
        ">f4" => (false, 4),
        ">f8" => (false, 8),
        other => return Err(cur.error(format!("unsupported dtype {other} (float32/float64 only)"))),
    };
    let fortran = match dict_value(header, "fortran_order") {
        Some("False") => false,
        Some("True") => true,
        _ => return Err(cur.error("bad fortran_order")),
    };
    let shape_text = dict_value(header, "shape").ok_or_else(|| cur.error("no shape"))?;
    let shape: Vec<usize> = shape_text
        .trim_matches(|c| c == '(' || c == ')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>().map_err(|_| cur.error(format!("bad shape {shape_text}"))))
        .collect::<Result<_>>()?;
    if shape.last() != Some(&3) || (fortran && shape.len() != 2) {
        return Err(cur.error(format!("shape {shape_text} is not (…, 3) (Fortran order: (N, 3) only)")));
    }
    let n = shape[..shape.len() - 1].iter().try_fold(1usize, |a, &d| a.checked_mul(d)).ok_or_else(|| cur.error("shape overflows"))?;
    let body = cur.take(n.checked_mul(3 * size).ok_or_else(|| cur.error("shape overflows"))?)?;
    let value = |i: usize| {
        let b = &body[i * size..(i + 1) * size];
        match (size, little) {
            (4, true) => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            (4, false) => f32::from_be_bytes([b[0], b[1], b[2], b[3]]),
            (_, true) => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32,
            (_, false) => f64::from_be_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32,
        }
    };
    let points = (0..n)
        .map(|i| if fortran { [value(i), value(n + i), value(2 * n + i)] } else { [value(3 * i), value(3 * i + 1), value(3 * i + 2)] })
        .collect();
    Ok(PointCloudData::from_raw(points, None))
}

/// The raw text of `'key': value` in a NumPy header dict (tuples kept whole).
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let start = header.find(&format!("'{key}'"))? + key.len() + 2;
    let rest = header[start..].trim_start().strip_prefix(':')?.trim_start();
    let end = if rest.starts_with('(') { rest.find(')')? + 1 } else { rest.find([',', '}'])? };
    Some(rest[..end].trim())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::GeometryError;

    fn npy(descr: &str, fortran: bool, shape: &str, body: &[u8]) -> Vec<u8> {
        let mut header = format!("{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}", if fortran { "True" } else { "False" });
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&[1, 0]);
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(body);
        out
    }

    #[test]
    fn float32_c_order_and_float64_fortran() {
        let body: Vec<u8> = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let c = read_npy(&npy("<f4", false, "(2, 3)", &body)).unwrap();
        assert_eq!(c.points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        let body: Vec<u8> = [1.0f64, 4.0, 2.0, 5.0, 3.0, 6.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let f = read_npy(&npy("<f8", true, "(2, 3)", &body)).unwrap();
        assert_eq!(f.points, c.points);
        // Organised (H, W, 3) arrays flatten row-major.
        let body: Vec<u8> = [0.0f32; 12].iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(read_npy(&npy("<f4", false, "(2, 2, 3)", &body)).unwrap().points.len(), 4);
    }

    #[test]
    fn malformed_files_are_errors() {
        let body = [0u8; 24];
        for bad in [
            npy("<i4", false, "(2, 3)", &body),
            npy("<f4", false, "(2, 4)", &body),
            npy("<f4", false, "(3, 3)", &body),
            b"\x93NUMPX".to_vec(),
        ] {
            assert!(matches!(read_npy(&bad), Err(GeometryError::Parse { .. })));
        }
    }
}
