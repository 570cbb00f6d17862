//! PLY reading (ascii, binary_little_endian, binary_big_endian) and binary PLY writing.

use super::{Cursor, PointCloudData, Scalar, bounded_capacity};
use crate::Point;
use crate::error::{GeometryError, Result};

const FORMAT: &str = "PLY";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Ascii,
    Binary { little: bool },
}

#[derive(Debug, Clone)]
enum Property {
    Scalar { name: String, ty: Scalar },
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

fn scalar(name: &str) -> Option<Scalar> {
    Some(match name {
        "char" | "int8" => Scalar::I8,
        "uchar" | "uint8" => Scalar::U8,
        "short" | "int16" => Scalar::I16,
        "ushort" | "uint16" => Scalar::U16,
        "int" | "int32" => Scalar::I32,
        "uint" | "uint32" => Scalar::U32,
        "float" | "float32" => Scalar::F32,
        "double" | "float64" => Scalar::F64,
        _ => return None,
    })
}

/// The header after the `ply` magic: the body's encoding and its elements.
fn parse_header(cur: &mut Cursor) -> Result<(Encoding, Vec<Element>)> {
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let line = cur.line()?;
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["end_header"] => break,
            ["format", f, _version] => {
                encoding = Some(match *f {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::Binary { little: true },
                    "binary_big_endian" => Encoding::Binary { little: false },
                    other => return Err(cur.error(format!("unknown format `{other}`"))),
                })
            }
            ["comment", ..] | ["obj_info", ..] | [] => {}
            ["element", name, count] => elements.push(Element {
                name: name.to_string(),
                count: count.parse().map_err(|_| cur.error(format!("bad element count `{count}`")))?,
                properties: Vec::new(),
            }),
            ["property", "list", c, i, _name] => {
                let (Some(count), Some(item)) = (scalar(c), scalar(i)) else {
                    return Err(cur.error(format!("bad list property `{line}`")));
                };
                elements.last_mut().ok_or_else(|| cur.error("property before element"))?.properties.push(Property::List { count, item });
            }
            ["property", t, name] => {
                let ty = scalar(t).ok_or_else(|| cur.error(format!("unknown property type `{t}`")))?;
                elements
                    .last_mut()
                    .ok_or_else(|| cur.error("property before element"))?
                    .properties
                    .push(Property::Scalar { name: name.to_string(), ty });
            }
            _ => return Err(cur.error(format!("unexpected header line `{line}`"))),
        }
    }
    let encoding = encoding.ok_or_else(|| cur.error("missing format line"))?;
    Ok((encoding, elements))
}

/// The body's values one at a time, in either encoding.
enum Values<'a> {
    Ascii(std::str::SplitAsciiWhitespace<'a>),
    Binary { little: bool },
}

impl<'a> Values<'a> {
    fn new(cur: &Cursor<'a>, encoding: Encoding) -> Result<Self> {
        Ok(match encoding {
            Encoding::Ascii => {
                Values::Ascii(std::str::from_utf8(cur.rest()).map_err(|_| cur.error("ascii body is not UTF-8"))?.split_ascii_whitespace())
            }
            Encoding::Binary { little } => Values::Binary { little },
        })
    }

    fn next(&mut self, ty: Scalar, cur: &mut Cursor<'a>) -> Result<f64> {
        match self {
            Values::Ascii(tokens) => {
                let t = tokens.next().ok_or_else(|| cur.error("unexpected end of ascii data"))?;
                t.parse::<f64>().map_err(|_| cur.error(format!("bad number `{t}`")))
            }
            Values::Binary { little } => Ok(ty.decode(cur.take(ty.size())?, *little)),
        }
    }
}

/// Reads the `vertex` element's `x y z` (and `nx ny nz` when present) from a PLY file.
pub fn read_ply(bytes: &[u8]) -> Result<PointCloudData> {
    read_elements(bytes, false).map(|(cloud, _)| cloud)
}

/// A triangle mesh from a PLY file: the vertices' `x y z` and the `face` element's vertex
/// index lists, polygons split into fans.
pub fn read_ply_mesh(bytes: &[u8]) -> Result<(Vec<Point>, Vec<[u32; 3]>)> {
    let (cloud, faces) = read_elements(bytes, true)?;
    let n = cloud.points.len();
    if let Some(bad) = faces.iter().flatten().find(|&&i| i as usize >= n) {
        return Err(GeometryError::Parse { format: FORMAT, reason: format!("face index {bad} past the {n} vertices") });
    }
    Ok((cloud.points, faces))
}

/// The vertices and, with `faces`, the `face` element's triangles.
fn read_elements(bytes: &[u8], faces: bool) -> Result<(PointCloudData, Vec<[u32; 3]>)> {
    let mut cur = Cursor::new(bytes, FORMAT);
    if cur.line()?.trim() != "ply" {
        return Err(cur.error("missing `ply` magic"));
    }
    let (encoding, elements) = parse_header(&mut cur)?;
    let vertex_pos = elements.iter().position(|e| e.name == "vertex").ok_or_else(|| cur.error("no vertex element"))?;
    let vertex = &elements[vertex_pos];
    let find = |n: &str| vertex.properties.iter().position(|p| matches!(p, Property::Scalar { name, .. } if name == n));
    let (Some(ix), Some(iy), Some(iz)) = (find("x"), find("y"), find("z")) else {
        return Err(cur.error("vertex element lacks x, y or z"));
    };
    let normal_idx = match (find("nx"), find("ny"), find("nz")) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let face_pos =
        if faces { Some(elements.iter().position(|e| e.name == "face").ok_or_else(|| cur.error("no face element"))?) } else { None };
    let mut values = Values::new(&cur, encoding)?;
    let available = bytes.len();
    let body_len = cur.rest().len();
    let mut points = Vec::new();
    let mut normals = Vec::new();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    let mut polygon: Vec<u32> = Vec::new();
    // Elements after the last one needed are not read.
    let last = face_pos.map_or(vertex_pos, |f| f.max(vertex_pos));
    for (e_idx, element) in elements.iter().enumerate().take(last + 1) {
        let is_vertex = e_idx == vertex_pos;
        let is_face = Some(e_idx) == face_pos;
        // Rows of no properties occupy no bytes: nothing to skip (and a huge count of them
        // would otherwise loop for ever).
        if element.properties.is_empty() {
            continue;
        }
        // Checked before reserving or reading: each row needs at least its fixed-size values
        // (binary) or one byte per value (ascii) from what follows the header.
        let (min_row, left) = match encoding {
            Encoding::Binary { .. } => (
                element
                    .properties
                    .iter()
                    .map(|p| match p {
                        Property::Scalar { ty, .. } => ty.size(),
                        Property::List { count, .. } => count.size(),
                    })
                    .sum(),
                cur.rest().len(),
            ),
            Encoding::Ascii => (element.properties.len(), body_len),
        };
        let needed = element.count as u128 * min_row as u128;
        if needed > left as u128 {
            return Err(GeometryError::CountExceedsData {
                format: FORMAT,
                what: format!("element `{}` ({} rows of at least {min_row} bytes)", element.name, element.count),
                count: element.count as u64,
                needed,
                available: left,
            });
        }
        if is_vertex {
            points.reserve(bounded_capacity(element.count, 3, available));
        }
        let mut row = vec![0.0f64; element.properties.len()];
        for _ in 0..element.count {
            for (p_idx, prop) in element.properties.iter().enumerate() {
                match prop {
                    Property::Scalar { ty, .. } => row[p_idx] = values.next(*ty, &mut cur)?,
                    Property::List { count, item } => {
                        let n = values.next(*count, &mut cur)?;
                        if !(n >= 0.0 && n <= available as f64) {
                            return Err(cur.error(format!("bad list length {n}")));
                        }
                        polygon.clear();
                        for _ in 0..n as usize {
                            let v = values.next(*item, &mut cur)?;
                            if is_face {
                                if !(v >= 0.0 && v < u32::MAX as f64 && v.fract() == 0.0) {
                                    return Err(cur.error(format!("bad vertex index {v}")));
                                }
                                polygon.push(v as u32);
                            }
                        }
                        if is_face {
                            triangles.extend((2..polygon.len()).map(|k| [polygon[0], polygon[k - 1], polygon[k]]));
                        }
                    }
                }
            }
            if is_vertex {
                points.push([row[ix] as f32, row[iy] as f32, row[iz] as f32]);
                if let Some([a, b, c]) = normal_idx {
                    normals.push([row[a] as f32, row[b] as f32, row[c] as f32]);
                }
            }
        }
    }
    Ok((PointCloudData::from_raw(points, normal_idx.map(|_| normals)), triangles))
}

/// Encodes a binary little-endian PLY with float `x y z` (and `nx ny nz`).
pub fn write_ply(points: &[Point], normals: Option<&[Point]>) -> Result<Vec<u8>> {
    if let Some(n) = normals
        && n.len() != points.len()
    {
        return Err(GeometryError::LengthMismatch { what: "normals", expected: points.len(), actual: n.len() });
    }
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by multigrasp-geometry\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
        points.len()
    );
    if normals.is_some() {
        header.push_str("property float nx\nproperty float ny\nproperty float nz\n");
    }
    header.push_str("end_header\n");
    let per_point = if normals.is_some() { 24 } else { 12 };
    let mut out = Vec::with_capacity(header.len() + points.len() * per_point);
    out.extend_from_slice(header.as_bytes());
    for (i, p) in points.iter().enumerate() {
        for c in p {
            out.extend_from_slice(&c.to_le_bytes());
        }
        if let Some(n) = normals {
            for c in &n[i] {
                out.extend_from_slice(&c.to_le_bytes());
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mesh_faces_are_read_as_triangle_fans_in_both_encodings() {
        let ascii = b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
element face 2\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n3 0 2 1\n";
        let (points, triangles) = read_ply_mesh(ascii).unwrap();
        assert_eq!(points.len(), 4);
        assert_eq!(triangles, vec![[0, 1, 2], [0, 2, 3], [0, 2, 1]]);
        let mut binary = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
element face 1\nproperty list uchar uint vertex_indices\nend_header\n"
            .to_vec();
        for v in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
            binary.extend(v.to_le_bytes());
        }
        binary.push(3);
        for i in [0u32, 1, 2] {
            binary.extend(i.to_le_bytes());
        }
        assert_eq!(read_ply_mesh(&binary).unwrap().1, vec![[0, 1, 2]]);
        // An index past the vertices and a file without faces are errors.
        let bad = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n\
element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n3 0 1 2\n";
        assert!(read_ply_mesh(bad).is_err());
        let cloud = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n";
        assert!(read_ply_mesh(cloud).is_err());
        assert_eq!(read_ply(cloud).unwrap().points.len(), 1);
    }

    #[test]
    fn ascii_with_faces_and_extra_properties() {
        let text = "ply\nformat ascii 1.0\ncomment hi\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0 255\n1 2 3 0\nnan 1 1 7\n3 0 1 2\n";
        let c = read_ply(text.as_bytes()).unwrap();
        assert_eq!(c.points, vec![[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]);
        assert_eq!(c.dropped_non_finite, 1);
        assert!(c.normals.is_none());
    }

    #[test]
    fn binary_roundtrip_and_big_endian() {
        let pts = vec![[0.5, -1.0, 2.0], [1.0e-3, 4.0, -0.25]];
        let ns = vec![[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]];
        let bytes = write_ply(&pts, Some(&ns)).unwrap();
        let c = read_ply(&bytes).unwrap();
        assert_eq!(c.points, pts);
        assert_eq!(c.normals.unwrap(), ns);

        let mut be =
            b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty double x\nproperty double y\nproperty double z\nend_header\n"
                .to_vec();
        for v in [1.5f64, -2.0, 0.25] {
            be.extend_from_slice(&v.to_be_bytes());
        }
        assert_eq!(read_ply(&be).unwrap().points, vec![[1.5, -2.0, 0.25]]);
    }

    #[test]
    fn malformed_files_are_errors() {
        for bad in [
            &b""[..],
            b"plx\n",
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
            b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n",
            b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty foo x\nend_header\n",
        ] {
            assert!(
                matches!(read_ply(bad), Err(GeometryError::Parse { .. } | GeometryError::CountExceedsData { .. })),
                "{:?}",
                std::str::from_utf8(bad)
            );
        }
        assert!(write_ply(&[[0.0; 3]], Some(&[])).is_err());
    }
}
