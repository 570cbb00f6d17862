//! Voxel quantisation with point↔voxel maps (MinkowskiEngine `sparse_quantize` semantics).
//!
//! Coordinates are `floor(xyz / voxel_size)`; points falling in one voxel share it. The
//! representative of a voxel is its lowest-index point (ME's `unique_map`), every point knows
//! its voxel (ME's `inverse_map`), and voxels are ordered by packed key, i.e. by
//! `(batch, z, y, x)`, which makes the order deterministic and rows contiguous.

use crate::Point;
use crate::coords::{pack_checked, sorted_order};
use crate::error::{GeometryError, Result, check_finite, check_positive};
use crate::kernel_map::CoordinateSet;

/// Quantisation of one or more clouds into a batched stride-1 coordinate set.
#[derive(Debug, Clone)]
pub struct Voxelization {
    voxel_size: f32,
    coords: CoordinateSet,
    point_to_voxel: Vec<u32>,
    voxel_to_point: Vec<u32>,
    voxel_point_offsets: Vec<u32>,
    voxel_points: Vec<u32>,
    batch_point_offsets: Vec<usize>,
}

impl Voxelization {
    /// Quantises a single cloud (batch index 0).
    pub fn new(points: &[Point], voxel_size: f32) -> Result<Self> {
        Self::batched(&[points], voxel_size)
    }

    /// Quantises several clouds; cloud `b` gets batch index `b`, and point indices run over the
    /// concatenation of the clouds in order.
    pub fn batched(clouds: &[&[Point]], voxel_size: f32) -> Result<Self> {
        check_positive("voxel_size", voxel_size as f64)?;
        let total: usize = clouds.iter().map(|c| c.len()).sum();
        if total == 0 {
            return Err(GeometryError::Empty { what: "point cloud" });
        }
        if total > u32::MAX as usize {
            return Err(GeometryError::InvalidCount { name: "points", value: total, reason: "at most u32::MAX points per voxelisation" });
        }
        let inv = 1.0 / voxel_size as f64;
        let mut point_keys: Vec<u64> = Vec::with_capacity(total);
        let mut batch_point_offsets = Vec::with_capacity(clouds.len() + 1);
        batch_point_offsets.push(0);
        for (batch, cloud) in clouds.iter().enumerate() {
            check_finite(cloud, "point cloud")?;
            let base = point_keys.len();
            for (i, p) in cloud.iter().enumerate() {
                let q = |c: f32| floor_to_i64(c as f64 * inv);
                let key = pack_checked(batch, [q(p[0]), q(p[1]), q(p[2])], base + i)?;
                point_keys.push(key);
            }
            batch_point_offsets.push(point_keys.len());
        }
        // Ordering points by (key, index) puts each voxel's lowest-index point first.
        let order = sorted_order(&point_keys);

        let mut keys = Vec::new();
        let mut point_to_voxel = vec![0u32; total];
        let mut voxel_to_point = Vec::new();
        let mut voxel_point_offsets = vec![0u32];
        let mut voxel_points = Vec::with_capacity(total);
        let mut previous = None;
        for &point in &order {
            let key = point_keys[point as usize];
            if previous != Some(key) {
                if previous.is_some() {
                    voxel_point_offsets.push(voxel_points.len() as u32);
                }
                previous = Some(key);
                keys.push(key);
                voxel_to_point.push(point);
            }
            point_to_voxel[point as usize] = (keys.len() - 1) as u32;
            voxel_points.push(point);
        }
        voxel_point_offsets.push(voxel_points.len() as u32);

        Ok(Self {
            voxel_size,
            coords: CoordinateSet::from_sorted_unique_keys(keys, 1),
            point_to_voxel,
            voxel_to_point,
            voxel_point_offsets,
            voxel_points,
            batch_point_offsets,
        })
    }

    /// Edge length of a voxel in metres.
    pub fn voxel_size(&self) -> f32 {
        self.voxel_size
    }

    /// The stride-1 coordinate set (voxel order of every per-voxel array).
    pub fn coords(&self) -> &CoordinateSet {
        &self.coords
    }

    /// Number of voxels.
    pub fn num_voxels(&self) -> usize {
        self.voxel_to_point.len()
    }

    /// Number of points quantised.
    pub fn num_points(&self) -> usize {
        self.point_to_voxel.len()
    }

    /// Voxel index of every point (ME `inverse_map`): gathers voxel features back to points.
    pub fn point_to_voxel(&self) -> &[u32] {
        &self.point_to_voxel
    }

    /// Representative (lowest-index) point of every voxel (ME `unique_map`).
    pub fn voxel_to_point(&self) -> &[u32] {
        &self.voxel_to_point
    }

    /// All points of voxel `v`, ascending.
    pub fn points_of_voxel(&self, v: usize) -> &[u32] {
        match (self.voxel_point_offsets.get(v), self.voxel_point_offsets.get(v + 1)) {
            (Some(&a), Some(&b)) => &self.voxel_points[a as usize..b as usize],
            _ => &[],
        }
    }

    /// Range of point indices belonging to batch item `b` in the concatenated input.
    pub fn batch_points(&self, b: usize) -> std::ops::Range<usize> {
        match (self.batch_point_offsets.get(b), self.batch_point_offsets.get(b + 1)) {
            (Some(&s), Some(&e)) => s..e,
            _ => 0..0,
        }
    }

    /// Number of batch items.
    pub fn batch_size(&self) -> usize {
        self.batch_point_offsets.len() - 1
    }
}

/// `floor(t)` as an integer (saturating far outside the `i64` range, where the packing rejects
/// it anyway). Cheaper than `f64::floor`, a libm call on baseline x86-64. f64 keeps the
/// quantisation exact at voxel boundaries for any f32 input.
#[inline]
fn floor_to_i64(t: f64) -> i64 {
    let q = t as i64;
    q.saturating_sub((q as f64 > t) as i64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::collections::BTreeMap;

    #[test]
    fn hand_computed_quantisation() {
        let pts = [[0.001, 0.001, 0.001], [-0.001, 0.0, 0.0], [0.004, 0.0049, 0.0], [0.012, -0.011, 0.02]];
        let v = Voxelization::new(&pts, 0.005).unwrap();
        assert_eq!(v.num_voxels(), 3);
        // Points 0 and 2 share voxel (0,0,0); point 1 is at x = -1.
        assert_eq!(v.point_to_voxel()[0], v.point_to_voxel()[2]);
        let rows: Vec<[i32; 4]> = v.coords().coords().collect();
        assert!(rows.contains(&[0, 0, 0, 0]));
        assert!(rows.contains(&[0, -1, 0, 0]));
        assert!(rows.contains(&[0, 2, -3, 4]));
        let shared = v.point_to_voxel()[0] as usize;
        assert_eq!(v.voxel_to_point()[shared], 0);
        assert_eq!(v.points_of_voxel(shared), &[0, 2]);
    }

    #[test]
    fn bad_input_is_an_error() {
        let pts = [[0.0, 0.0, 0.0]];
        assert!(matches!(Voxelization::new(&pts, 0.0), Err(GeometryError::InvalidParameter { .. })));
        assert!(Voxelization::new(&pts, f32::NAN).is_err());
        assert!(matches!(Voxelization::new(&[], 0.005), Err(GeometryError::Empty { .. })));
        assert!(matches!(Voxelization::new(&[[f32::NAN, 0.0, 0.0]], 0.005), Err(GeometryError::NonFinitePoint { index: 0, .. })));
        assert!(matches!(Voxelization::new(&[[1.0e6, 0.0, 0.0]], 0.005), Err(GeometryError::CoordinateOutOfRange { .. })));
    }

    #[test]
    fn batches_do_not_share_voxels() {
        let a = [[0.001, 0.0, 0.0]];
        let b = [[0.001, 0.0, 0.0], [0.002, 0.0, 0.0]];
        let v = Voxelization::batched(&[&a, &b], 0.005).unwrap();
        assert_eq!(v.num_voxels(), 2);
        assert_eq!(v.batch_points(1), 1..3);
        let rows: Vec<[i32; 4]> = v.coords().coords().collect();
        assert_eq!(rows, vec![[0, 0, 0, 0], [1, 0, 0, 0]]);
    }

    #[test]
    fn floor_matches_std() {
        for t in [0.0f64, -0.0, 0.5, -0.5, 1.0, -1.0, 2.999, -2.999, 1e300, -1e300, 4.5e15, -4.5e15] {
            let expect = t.floor() as i64;
            assert_eq!(floor_to_i64(t), expect, "{t}");
        }
    }

    proptest! {
        #[test]
        fn matches_brute_force(pts in proptest::collection::vec(prop::array::uniform3(-0.05f32..0.05), 1..300)) {
            let voxel = 0.007;
            let v = Voxelization::new(&pts, voxel).unwrap();
            let mut reference: BTreeMap<[i64; 3], Vec<usize>> = BTreeMap::new();
            for (i, p) in pts.iter().enumerate() {
                let c = p.map(|c| (c as f64 / voxel as f64).floor() as i64);
                reference.entry(c).or_default().push(i);
            }
            prop_assert_eq!(v.num_voxels(), reference.len());
            prop_assert_eq!(v.voxel_point_offsets.len(), v.num_voxels() + 1);
            for (i, p) in pts.iter().enumerate() {
                let vox = v.point_to_voxel()[i] as usize;
                let row = v.coords().coord(vox);
                let c = p.map(|c| (c as f64 / voxel as f64).floor() as i64);
                prop_assert_eq!([row[1] as i64, row[2] as i64, row[3] as i64], c);
                let members = &reference[&c];
                prop_assert_eq!(v.voxel_to_point()[vox] as usize, members[0]);
                let got: Vec<usize> = v.points_of_voxel(vox).iter().map(|&i| i as usize).collect();
                prop_assert_eq!(&got, members);
            }
        }
    }
}
