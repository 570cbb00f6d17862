//! PCD (Point Cloud Library) reading: `DATA ascii`, `binary` and `binary_compressed` (LZF).

use super::{Cursor, PointCloudData, Scalar, bounded_capacity};
use crate::error::{GeometryError, Result};

const FORMAT: &str = "PCD";

struct Field {
    name: String,
    ty: Scalar,
    count: usize,
}

fn scalar(ty: &str, size: usize) -> Option<Scalar> {
    Some(match (ty, size) {
        ("I", 1) => Scalar::I8,
        ("I", 2) => Scalar::I16,
        ("I", 4) => Scalar::I32,
        ("I", 8) => Scalar::I64,
        ("U", 1) => Scalar::U8,
        ("U", 2) => Scalar::U16,
        ("U", 4) => Scalar::U32,
        ("U", 8) => Scalar::U64,
        ("F", 4) => Scalar::F32,
        ("F", 8) => Scalar::F64,
        _ => return None,
    })
}

/// What a PCD header says: the fields of a row, where each starts in a row of values, the
/// number of points and the body's encoding.
struct PcdHeader {
    fields: Vec<Field>,
    /// Column of the first value of each field in a row of values.
    column: Vec<usize>,
    values_per_row: usize,
    /// Bytes of one row in the binary encodings.
    row_bytes: usize,
    points: usize,
    data: String,
}

impl PcdHeader {
    fn parse(cur: &mut Cursor) -> Result<Self> {
        let (mut names, mut sizes, mut types, mut counts) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let (mut width, mut height, mut points_n) = (None, None, None);
        let parse = |cur: &Cursor, v: &str| v.parse::<usize>().map_err(|_| cur.error(format!("bad number `{v}`")));
        let data = loop {
            let line = cur.line()?;
            let mut words = line.split_whitespace();
            let Some(key) = words.next() else { continue };
            let rest: Vec<&str> = words.collect();
            match key {
                k if k.starts_with('#') => {}
                "VERSION" | "VIEWPOINT" => {}
                "FIELDS" => names = rest.iter().map(|s| s.to_string()).collect(),
                "SIZE" => sizes = rest.iter().map(|v| parse(cur, v)).collect::<Result<_>>()?,
                "TYPE" => types = rest.iter().map(|s| s.to_string()).collect(),
                "COUNT" => counts = rest.iter().map(|v| parse(cur, v)).collect::<Result<_>>()?,
                "WIDTH" => width = rest.first().map(|v| parse(cur, v)).transpose()?,
                "HEIGHT" => height = rest.first().map(|v| parse(cur, v)).transpose()?,
                "POINTS" => points_n = rest.first().map(|v| parse(cur, v)).transpose()?,
                "DATA" => break rest.first().map(|s| s.to_string()).unwrap_or_default(),
                other => return Err(cur.error(format!("unknown header key `{other}`"))),
            }
        };
        if counts.is_empty() {
            counts = vec![1; names.len()];
        }
        if names.is_empty() || sizes.len() != names.len() || types.len() != names.len() || counts.len() != names.len() {
            return Err(cur.error("FIELDS, SIZE, TYPE and COUNT disagree in length"));
        }
        let fields: Vec<Field> = names
            .into_iter()
            .zip(sizes.iter().zip(types.iter()).zip(counts.iter()))
            .map(|(name, ((&size, ty), &count))| {
                scalar(ty, size).map(|ty| Field { name, ty, count }).ok_or_else(|| cur.error(format!("unsupported TYPE {ty} SIZE {size}")))
            })
            .collect::<Result<_>>()?;
        // A field of no values would make rows of no bytes: a huge POINTS then costs nothing to
        // claim, and the x/y/z columns would point past the row.
        if let Some(f) = fields.iter().find(|f| f.count == 0) {
            return Err(cur.error(format!("COUNT of field `{}` is 0; every field holds at least one value", f.name)));
        }
        let points = match (points_n, width, height) {
            (Some(n), _, _) => n,
            (None, Some(w), Some(h)) => w.checked_mul(h).ok_or_else(|| cur.error("WIDTH × HEIGHT overflows"))?,
            _ => return Err(cur.error("missing POINTS")),
        };
        let mut column = Vec::with_capacity(fields.len());
        let mut acc = 0usize;
        for f in &fields {
            column.push(acc);
            acc = acc.checked_add(f.count).ok_or_else(|| cur.error("COUNT overflows"))?;
        }
        let row_bytes = fields
            .iter()
            .try_fold(0usize, |a, f| f.count.checked_mul(f.ty.size()).and_then(|b| a.checked_add(b)))
            .ok_or_else(|| cur.error("row size overflows"))?;
        if points.checked_mul(acc).is_none() {
            return Err(cur.error("POINTS × values per row overflows"));
        }
        Ok(PcdHeader { fields, column, values_per_row: acc, row_bytes, points, data })
    }

    /// The header's POINTS need `needed` bytes but `available` follow it.
    fn exceeds(&self, needed: u128, available: usize) -> GeometryError {
        GeometryError::CountExceedsData {
            format: FORMAT,
            what: format!("POINTS ({} values of {} bytes a row)", self.values_per_row, self.row_bytes),
            count: self.points as u64,
            needed,
            available,
        }
    }

    fn find(&self, name: &str) -> Option<usize> {
        self.fields.iter().position(|f| f.name == name)
    }

    /// Row-major values of an `ascii` body.
    fn ascii_rows(&self, cur: &Cursor, rest: &[u8], rows: &mut Vec<f64>) -> Result<()> {
        let values = self.points * self.values_per_row;
        // Every value takes at least one byte of text.
        if values > rest.len() {
            return Err(self.exceeds(values as u128, rest.len()));
        }
        let text = std::str::from_utf8(rest).map_err(|_| cur.error("ascii body is not UTF-8"))?;
        let mut tokens = text.split_ascii_whitespace();
        for _ in 0..values {
            let t = tokens.next().ok_or_else(|| cur.error("unexpected end of ascii data"))?;
            rows.push(t.parse::<f64>().map_err(|_| cur.error(format!("bad number `{t}`")))?);
        }
        Ok(())
    }

    /// Row-major values of a `binary` body (rows of little-endian fields).
    fn binary_rows(&self, rest: &[u8], rows: &mut Vec<f64>) -> Result<()> {
        let needed = self.points as u128 * self.row_bytes as u128;
        if needed > rest.len() as u128 {
            return Err(self.exceeds(needed, rest.len()));
        }
        let body = needed as usize;
        let mut c = Cursor::new(&rest[..body], FORMAT);
        for _ in 0..self.points {
            for f in &self.fields {
                for _ in 0..f.count {
                    rows.push(f.ty.decode(c.take(f.ty.size())?, true));
                }
            }
        }
        Ok(())
    }

    /// Row-major values of a `binary_compressed` body: LZF over each field's values stored
    /// contiguously (column-major).
    fn compressed_rows(&self, cur: &Cursor, rest: &[u8], rows: &mut Vec<f64>) -> Result<()> {
        let n = self.points;
        let mut c = Cursor::new(rest, FORMAT);
        let word = |c: &mut Cursor| -> Result<usize> {
            let b = c.take(4)?;
            Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
        };
        let (compressed, raw_len) = (word(&mut c)?, word(&mut c)?);
        if n.checked_mul(self.row_bytes) != Some(raw_len) {
            return Err(cur.error("uncompressed size disagrees with POINTS × row size"));
        }
        let body = c.take(compressed)?;
        // Checked before anything of that size is allocated: the header's sizes are untrusted.
        if raw_len > body.len().saturating_mul(LZF_MAX_EXPANSION) {
            return Err(cur.error(format!("uncompressed size {raw_len} is more than LZF expands {} bytes to", body.len())));
        }
        let raw = lzf_decompress(body, raw_len).ok_or_else(|| cur.error("corrupt LZF data"))?;
        rows.resize(n * self.values_per_row, 0.0);
        let mut offset = 0;
        for (fi, f) in self.fields.iter().enumerate() {
            for i in 0..n {
                for k in 0..f.count {
                    let at = offset + (i * f.count + k) * f.ty.size();
                    rows[i * self.values_per_row + self.column[fi] + k] = f.ty.decode(&raw[at..at + f.ty.size()], true);
                }
            }
            offset += n * f.count * f.ty.size();
        }
        Ok(())
    }
}

/// Reads `x y z` (and `normal_x normal_y normal_z` when present) from a PCD file.
pub fn read_pcd(bytes: &[u8]) -> Result<PointCloudData> {
    let mut cur = Cursor::new(bytes, FORMAT);
    let header = PcdHeader::parse(&mut cur)?;
    let (Some(ix), Some(iy), Some(iz)) = (header.find("x"), header.find("y"), header.find("z")) else {
        return Err(cur.error("no x, y, z fields"));
    };
    let normal_fields = match (header.find("normal_x"), header.find("normal_y"), header.find("normal_z")) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let rest = cur.rest();
    let n = header.points;
    let mut rows: Vec<f64> = Vec::with_capacity(bounded_capacity(n, header.row_bytes.max(1), rest.len()) * header.values_per_row);
    match header.data.as_str() {
        "ascii" => header.ascii_rows(&cur, rest, &mut rows)?,
        "binary" => header.binary_rows(rest, &mut rows)?,
        "binary_compressed" => header.compressed_rows(&cur, rest, &mut rows)?,
        other => return Err(cur.error(format!("unknown DATA `{other}`"))),
    }
    let pick = |i: usize, fi: usize| rows[i * header.values_per_row + header.column[fi]] as f32;
    let points = (0..n).map(|i| [pick(i, ix), pick(i, iy), pick(i, iz)]).collect();
    let normals = normal_fields.map(|[a, b, c]| (0..n).map(|i| [pick(i, a), pick(i, b), pick(i, c)]).collect());
    Ok(PointCloudData::from_raw(points, normals))
}

/// Most output bytes one input byte of LZF yields: a 3-byte back reference copies 264 bytes.
pub(crate) const LZF_MAX_EXPANSION: usize = 88;

/// LZF decompression (liblzf format, as PCL writes it); `None` on corrupt input, and on an
/// `out_len` more than `input` can expand to (checked before anything that size is allocated).
pub(crate) fn lzf_decompress(input: &[u8], out_len: usize) -> Option<Vec<u8>> {
    if out_len > input.len().saturating_mul(LZF_MAX_EXPANSION) {
        return None;
    }
    let mut out = Vec::with_capacity(out_len);
    let mut i = 0;
    while i < input.len() {
        let ctrl = input[i] as usize;
        i += 1;
        if ctrl < 32 {
            // Literal run of ctrl + 1 bytes.
            let run = ctrl + 1;
            out.extend_from_slice(input.get(i..i + run)?);
            i += run;
        } else {
            // Back reference: length (ctrl >> 5) + 2, extended by one byte when 7.
            let mut len = ctrl >> 5;
            if len == 7 {
                len += *input.get(i)? as usize;
                i += 1;
            }
            len += 2;
            let back = ((ctrl & 0x1f) << 8) + *input.get(i)? as usize + 1;
            i += 1;
            let start = out.len().checked_sub(back)?;
            for k in 0..len {
                let b = out[start + k];
                out.push(b);
            }
        }
        if out.len() > out_len {
            return None;
        }
    }
    (out.len() == out_len).then_some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::GeometryError;

    const HEADER: &str = "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\n";

    #[test]
    fn ascii_and_binary() {
        let text = format!("{HEADER}DATA ascii\n1 2 3 0\nnan nan nan 0\n");
        let c = read_pcd(text.as_bytes()).unwrap();
        assert_eq!(c.points, vec![[1.0, 2.0, 3.0]]);
        assert_eq!(c.dropped_non_finite, 1);

        let mut bin = format!("{HEADER}DATA binary\n").into_bytes();
        for (p, rgb) in [([0.5f32, 1.0, -1.0], 7u32), ([2.0, 3.0, 4.0], 9)] {
            for v in p {
                bin.extend_from_slice(&v.to_le_bytes());
            }
            bin.extend_from_slice(&rgb.to_le_bytes());
        }
        assert_eq!(read_pcd(&bin).unwrap().points, vec![[0.5, 1.0, -1.0], [2.0, 3.0, 4.0]]);
    }

    #[test]
    fn binary_compressed_with_literals_and_back_references() {
        // Column-major: x x, y y, z z, rgb rgb, then LZF: one literal run, then a back reference
        // repeating the last 8 bytes (the rgb column reuses the z column's bytes).
        let mut raw = Vec::new();
        for v in [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0] {
            raw.extend_from_slice(&v.to_le_bytes());
        }
        let mut lzf = vec![23u8];
        lzf.extend_from_slice(&raw);
        // Back reference of 8 bytes (len field 6 → 6 + 2) at distance 8 (offset field 7).
        lzf.extend_from_slice(&[(6 << 5) as u8, 7]);
        let mut full_raw = raw.clone();
        full_raw.extend_from_slice(&raw[16..24]);
        assert_eq!(lzf_decompress(&lzf, full_raw.len()).unwrap(), full_raw);

        let mut file = format!("{HEADER}DATA binary_compressed\n").into_bytes();
        file.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
        file.extend_from_slice(&(full_raw.len() as u32).to_le_bytes());
        file.extend_from_slice(&lzf);
        assert_eq!(read_pcd(&file).unwrap().points, vec![[1.0, 3.0, 5.0], [2.0, 4.0, 6.0]]);
    }

    #[test]
    fn malformed_files_are_errors() {
        for bad in [
            format!("{HEADER}DATA binary\n\x01\x02"),
            format!("{HEADER}DATA ascii\n1 2 3\n"),
            format!("{HEADER}DATA zip\n"),
            "FIELDS x y\nSIZE 4 4\nTYPE F F\nPOINTS 0\nDATA ascii\n".to_string(),
            "FIELDS x y z\nSIZE 4 4\nTYPE F F F\nPOINTS 0\nDATA ascii\n".to_string(),
            // Counts whose products overflow are errors, not panics.
            "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 9223372036854775807\nDATA ascii\n1 2 3\n".to_string(),
            "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 18446744073709551615\nPOINTS 1\nDATA binary\n".to_string(),
        ] {
            assert!(matches!(read_pcd(bad.as_bytes()), Err(GeometryError::Parse { .. } | GeometryError::CountExceedsData { .. })), "{bad}");
        }
        // A compressed body that claims 1.6 GB from one byte is refused before allocating it.
        let mut huge = b"FIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nPOINTS 100000000\nDATA binary_compressed\n".to_vec();
        huge.extend_from_slice(&1u32.to_le_bytes());
        huge.extend_from_slice(&1_600_000_000u32.to_le_bytes());
        huge.push(0);
        let err = read_pcd(&huge).unwrap_err().to_string();
        assert!(err.contains("more than LZF expands"), "{err}");
        assert!(lzf_decompress(&[0xE0, 0xFF, 0x00], 10).is_none());
    }
}
