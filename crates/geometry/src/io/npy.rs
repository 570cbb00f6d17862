//! NumPy `.npy` arrays, the one codec of the workspace: the planners' grasp export, the
//! simulator's dataset files and point-cloud input all go through it.
//!
//! Reading takes untrusted bytes: every length is checked against the bytes present before
//! anything is allocated, and shape products are checked for overflow. Plain numeric dtypes
//! of either byte order are read; C order, or Fortran order for arrays of at most two
//! dimensions (what `np.save` writes for a transposed `(N, 3)` cloud). Writing produces
//! format 1.0, C order, little endian, the header padded to 64 bytes as NumPy does.

use super::{Cursor, PointCloudData};
use crate::error::{GeometryError, Result};

const FORMAT: &str = "NPY";
const MAGIC: &[u8] = b"\x93NUMPY";
/// Magic, version and the u16 header length of format 1.0.
const PREAMBLE_V1: usize = 10;
/// NumPy aligns the start of the data to this many bytes.
const HEADER_ALIGN: usize = 64;

/// An element type the codec reads and writes.
pub trait NpyElement: Copy {
    /// NumPy's kind character: `f` float, `u` unsigned, `i` signed integer.
    const KIND: char;
    const SIZE: usize;
    /// From `SIZE` bytes in the given byte order.
    fn from_bytes(bytes: &[u8], little_endian: bool) -> Self;
    fn write_le(self, out: &mut Vec<u8>);
}

macro_rules! npy_element {
    ($t:ty, $kind:expr) => {
        impl NpyElement for $t {
            const KIND: char = $kind;
            const SIZE: usize = std::mem::size_of::<$t>();
            fn from_bytes(bytes: &[u8], little_endian: bool) -> Self {
                let mut b = [0u8; std::mem::size_of::<$t>()];
                b.copy_from_slice(bytes);
                if little_endian { <$t>::from_le_bytes(b) } else { <$t>::from_be_bytes(b) }
            }
            fn write_le(self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
        }
    };
}

npy_element!(f32, 'f');
npy_element!(f64, 'f');
npy_element!(u8, 'u');
npy_element!(u16, 'u');
npy_element!(u32, 'u');
npy_element!(u64, 'u');
npy_element!(i32, 'i');
npy_element!(i64, 'i');

/// What a header says about the array that follows it.
#[derive(Clone, Debug, PartialEq, Eq)]
struct NpyHeader {
    shape: Vec<u64>,
    /// Kind character and element size, e.g. `('f', 4)` for float32.
    kind: char,
    size: usize,
    little_endian: bool,
    fortran_order: bool,
}

impl NpyHeader {
    fn descr(&self) -> String {
        format!(
            "{}{}{}",
            if self.size == 1 {
                '|'
            } else if self.little_endian {
                '<'
            } else {
                '>'
            },
            self.kind,
            self.size
        )
    }
}

fn parse_error(reason: impl Into<String>) -> GeometryError {
    GeometryError::Parse { format: FORMAT, reason: reason.into() }
}

/// Parses the header and returns it with the array's bytes (exactly the shape's worth).
fn parse(bytes: &[u8]) -> Result<(NpyHeader, &[u8])> {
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
    let mut chars = descr.chars();
    let little_endian = match chars.next() {
        Some('<') | Some('|') | Some('=') => true,
        Some('>') => false,
        _ => return Err(cur.error(format!("unsupported dtype {descr}"))),
    };
    let kind = chars.next().filter(|k| matches!(k, 'f' | 'u' | 'i')).ok_or_else(|| cur.error(format!("unsupported dtype {descr}")))?;
    let size: usize = chars.as_str().parse().map_err(|_| cur.error(format!("unsupported dtype {descr}")))?;
    if !matches!(size, 1 | 2 | 4 | 8) {
        return Err(cur.error(format!("unsupported dtype {descr}")));
    }
    let fortran_order = match dict_value(header, "fortran_order") {
        Some("False") => false,
        Some("True") => true,
        _ => return Err(cur.error("bad fortran_order")),
    };
    let shape_text = dict_value(header, "shape").ok_or_else(|| cur.error("no shape"))?;
    let shape: Vec<u64> = shape_text
        .trim_matches(|c| c == '(' || c == ')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<u64>().map_err(|_| cur.error(format!("bad shape {shape_text}"))))
        .collect::<Result<_>>()?;
    if fortran_order && shape.len() > 2 {
        return Err(cur.error(format!("shape {shape_text} in Fortran order (at most two dimensions are read)")));
    }
    let count = shape.iter().try_fold(1u64, |a, &d| a.checked_mul(d)).ok_or_else(|| cur.error("shape overflows"))?;
    let needed = count as u128 * size as u128;
    let available = cur.rest().len();
    if needed > available as u128 {
        return Err(GeometryError::CountExceedsData {
            format: FORMAT,
            what: format!("shape {shape_text} of {kind}{size} elements"),
            count,
            needed,
            available,
        });
    }
    let body = cur.take(needed as usize)?;
    Ok((NpyHeader { shape, kind, size, little_endian, fortran_order }, body))
}

/// The array's elements in C order, as `T` (the file's dtype must be `T`'s kind and size).
pub fn decode_npy<T: NpyElement>(bytes: &[u8]) -> Result<(Vec<u64>, Vec<T>)> {
    let (header, body) = parse(bytes)?;
    if header.kind != T::KIND || header.size != T::SIZE {
        return Err(parse_error(format!("dtype {} where {}{} was expected", header.descr(), T::KIND, T::SIZE)));
    }
    Ok((header.shape.clone(), elements(&header, body)))
}

/// A float array (float32 or float64 in the file) as f32, in C order.
pub fn decode_npy_f32(bytes: &[u8]) -> Result<(Vec<u64>, Vec<f32>)> {
    let (header, body) = parse(bytes)?;
    let values = match (header.kind, header.size) {
        ('f', 4) => elements::<f32>(&header, body),
        ('f', 8) => elements::<f64>(&header, body).into_iter().map(|v| v as f32).collect(),
        _ => return Err(parse_error(format!("unsupported dtype {} (float32/float64 only)", header.descr()))),
    };
    Ok((header.shape, values))
}

/// Elements of a parsed body, reordered to C order when the file is in Fortran order.
fn elements<T: NpyElement>(header: &NpyHeader, body: &[u8]) -> Vec<T> {
    let stored: Vec<T> = body.chunks_exact(T::SIZE).map(|b| T::from_bytes(b, header.little_endian)).collect();
    match (header.fortran_order, header.shape.as_slice()) {
        (true, &[rows, cols]) => {
            let (rows, cols) = (rows as usize, cols as usize);
            (0..rows * cols).map(|i| stored[(i % cols) * rows + i / cols]).collect()
        }
        _ => stored,
    }
}

/// Encodes a C-order array of `shape` (format 1.0, little endian).
pub fn encode_npy<T: NpyElement>(shape: &[u64], data: &[T]) -> Result<Vec<u8>> {
    let count = shape.iter().try_fold(1u64, |a, &d| a.checked_mul(d)).and_then(|n| usize::try_from(n).ok());
    let Some(count) = count else {
        return Err(GeometryError::InvalidCount { name: "npy shape", value: shape.len(), reason: "element count overflows" });
    };
    if count != data.len() {
        return Err(GeometryError::LengthMismatch { what: "npy array for its shape", expected: count, actual: data.len() });
    }
    let header = NpyHeader { shape: shape.to_vec(), kind: T::KIND, size: T::SIZE, little_endian: true, fortran_order: false };
    let dims: String = shape.iter().map(|d| format!("{d}, ")).collect();
    let mut dict = format!("{{'descr': '{}', 'fortran_order': False, 'shape': ({dims}), }}", header.descr());
    let pad = HEADER_ALIGN - 1 - (PREAMBLE_V1 + dict.len()) % HEADER_ALIGN;
    dict.extend(std::iter::repeat_n(' ', pad));
    dict.push('\n');
    let header_len = u16::try_from(dict.len()).map_err(|_| GeometryError::InvalidCount {
        name: "npy shape",
        value: shape.len(),
        reason: "too many dimensions for a format 1.0 header",
    })?;
    let mut out = Vec::with_capacity(PREAMBLE_V1 + dict.len() + data.len() * T::SIZE);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&header_len.to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    for &v in data {
        v.write_le(&mut out);
    }
    Ok(out)
}

/// Reads an `.npy` point array: float32 or float64, shape `(…, 3)` (Fortran order: `(N, 3)`).
pub fn read_npy(bytes: &[u8]) -> Result<PointCloudData> {
    let (shape, values) = decode_npy_f32(bytes)?;
    if shape.last() != Some(&3) {
        return Err(parse_error(format!("shape {shape:?} is not (…, 3)")));
    }
    let points = values.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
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
        let body: Vec<u8> = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0].iter().flat_map(|v| v.to_be_bytes()).collect();
        assert_eq!(read_npy(&npy(">f4", false, "(2, 3)", &body)).unwrap().points, c.points);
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
            npy("<f4", true, "(2, 1, 3)", &body),
            npy("<c8", false, "(2, 3)", &body),
            // A shape whose element count overflows, and one far larger than the bytes present.
            npy("<f4", false, "(18446744073709551615, 3)", &body),
            npy("<f4", false, "(1000000000000, 3)", &body),
            b"\x93NUMPX".to_vec(),
        ] {
            assert!(matches!(read_npy(&bad), Err(GeometryError::Parse { .. } | GeometryError::CountExceedsData { .. })));
        }
    }

    #[test]
    fn encode_round_trips_and_matches_numpy_layout() {
        let data: Vec<u16> = (0..12).collect();
        let bytes = encode_npy(&[3, 4], &data).unwrap();
        // NumPy's alignment: the data starts on a 64-byte boundary, the header ends in '\n'.
        let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((PREAMBLE_V1 + header_len) % 64, 0);
        assert_eq!(bytes[PREAMBLE_V1 + header_len - 1], b'\n');
        let text = std::str::from_utf8(&bytes[PREAMBLE_V1..PREAMBLE_V1 + header_len]).unwrap();
        assert!(text.starts_with("{'descr': '<u2', 'fortran_order': False, 'shape': (3, 4, ), }"), "{text}");
        assert_eq!(decode_npy::<u16>(&bytes).unwrap(), (vec![3, 4], data));
        let bytes = encode_npy(&[5], &[1u8, 2, 3, 4, 5]).unwrap();
        assert_eq!(decode_npy::<u8>(&bytes).unwrap(), (vec![5], vec![1, 2, 3, 4, 5]));
        // The wrong element type is an error, not a reinterpretation.
        assert!(matches!(decode_npy::<u32>(&bytes), Err(GeometryError::Parse { .. })));
        let floats = encode_npy(&[2, 3], &[1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
        assert_eq!(read_npy(&floats).unwrap().points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        assert!(encode_npy(&[2, 2], &[1.0f32]).is_err());
        let empty = encode_npy::<f32>(&[0, 17], &[]).unwrap();
        assert_eq!(decode_npy_f32(&empty).unwrap(), (vec![0, 17], vec![]));
    }
}
