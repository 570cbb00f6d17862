//! A cloud on the wire: `PointCloud.xyz_le_f32`, packed little-endian f32 triples.

use multigrasp_geometry::Point;

/// Bytes per packed point.
pub const XYZ_BYTES: usize = 12;

/// Packs points as the wire's little-endian f32 triples.
pub fn pack_xyz(points: &[Point]) -> Vec<u8> {
    points.iter().flatten().flat_map(|v| v.to_le_bytes()).collect()
}

/// The points of packed bytes, whole triples only (a trailing partial triple is not read:
/// callers check the length first).
pub fn xyz_points(bytes: &[u8]) -> impl Iterator<Item = Point> + '_ {
    let f = |b: &[u8]| f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    bytes.chunks_exact(XYZ_BYTES).map(move |c| [f(&c[0..4]), f(&c[4..8]), f(&c[8..12])])
}

/// The points of packed little-endian f32 triples; `None` when the length is not a
/// multiple of 12 bytes.
pub fn unpack_xyz(bytes: &[u8]) -> Option<Vec<Point>> {
    bytes.len().is_multiple_of(XYZ_BYTES).then(|| xyz_points(bytes).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packing_round_trips_and_a_partial_triple_is_refused() {
        let points = vec![[0.1, -2.0, 3.5], [f32::NAN, 0.0, f32::INFINITY]];
        let bytes = pack_xyz(&points);
        assert_eq!(bytes.len(), 24);
        assert_eq!(&bytes[0..4], &0.1f32.to_le_bytes());
        let back = unpack_xyz(&bytes).unwrap();
        assert_eq!(back[0], points[0]);
        assert!(back[1][0].is_nan() && back[1][2] == f32::INFINITY);
        assert_eq!(unpack_xyz(&bytes[..23]), None);
        assert_eq!(xyz_points(&bytes[..23]).count(), 1);
    }
}
