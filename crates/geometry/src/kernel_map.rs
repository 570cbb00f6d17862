//! Coordinate sets per tensor stride and kernel maps for sparse convolution, with
//! MinkowskiEngine's conventions (SPEC §3):
//!
//! - coordinates of a stride-`s` tensor are stride-1 voxel coordinates that are multiples of `s`;
//! - kernel offset index `k = i_x + K·(i_y + K·i_z)` (x fastest);
//! - odd `K` (submanifold): offset `(i − K/2)·s`; even `K` (strided): offset `i·s`, `i ∈ [0, K)`;
//! - a map lists, per offset `k`, pairs `(in, out)` meaning `out[u] += in[u + offset_k] · W[k]`;
//! - a transposed convolution uses the strided map with `in` and `out` swapped.

use rayon::prelude::*;

use crate::coords::{CoordHashMap, key_x, pack, row_of, unpack, unpack_row};
use crate::error::{GeometryError, Result};

/// Largest odd kernel size accepted (MinkUNet uses 5 and 3; 7³ = 343 offsets is already large).
pub const MAX_KERNEL_SIZE: u32 = 9;
/// Rows handled per parallel task when building submanifold maps: large enough to amortise
/// task overhead, small enough to balance two to sixteen cores on a 20 000-voxel frame.
const ROWS_PER_TASK: usize = 512;

/// The voxels of a sparse tensor at one tensor stride, sorted by `(batch, z, y, x)`.
#[derive(Debug, Clone)]
pub struct CoordinateSet {
    stride: u32,
    keys: Vec<u64>,
    /// Start of every `(batch, z, y)` row in `keys`, plus a final end marker.
    row_starts: Vec<u32>,
    /// Row part of a key → row index.
    rows: CoordHashMap,
}

impl CoordinateSet {
    /// Builds a set from keys that are already sorted ascending and unique.
    pub(crate) fn from_sorted_unique_keys(keys: Vec<u64>, stride: u32) -> Self {
        let mut row_starts = Vec::new();
        let mut rows = CoordHashMap::with_capacity(keys.len() / 2 + 1);
        for (i, &k) in keys.iter().enumerate() {
            if i == 0 || row_of(keys[i - 1]) != row_of(k) {
                rows.insert_if_absent(row_of(k), row_starts.len() as u32);
                row_starts.push(i as u32);
            }
        }
        row_starts.push(keys.len() as u32);
        Self {
            stride,
            keys,
            row_starts,
            rows,
        }
    }

    /// Builds a set from `[batch, x, y, z]` rows (any order, duplicates merged). Every
    /// coordinate must be a multiple of `stride`, which must be a power of two.
    pub fn from_coords(coords: &[[i32; 4]], stride: u32) -> Result<Self> {
        if stride == 0 || !stride.is_power_of_two() {
            return Err(GeometryError::InvalidStride {
                stride,
                reason: "tensor strides are powers of two",
            });
        }
        let mut keys = Vec::with_capacity(coords.len());
        for (index, c) in coords.iter().enumerate() {
            if c[0] < 0 {
                return Err(GeometryError::BatchOutOfRange {
                    batch: 0,
                    max: crate::coords::BATCH_MAX,
                });
            }
            if c[1..].iter().any(|&v| v.rem_euclid(stride as i32) != 0) {
                return Err(GeometryError::InvalidStride {
                    stride,
                    reason: "coordinates must be multiples of the tensor stride",
                });
            }
            let key = pack(c[0] as u32, [c[1], c[2], c[3]]).ok_or(
                GeometryError::CoordinateOutOfRange {
                    index,
                    coord: [c[1] as i64, c[2] as i64, c[3] as i64],
                    limit: crate::coords::COORD_MAX as i64,
                },
            )?;
            keys.push(key);
        }
        keys.sort_unstable();
        keys.dedup();
        Ok(Self::from_sorted_unique_keys(keys, stride))
    }

    /// Tensor stride of the set.
    pub fn stride(&self) -> u32 {
        self.stride
    }

    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// Whether the set holds no voxel.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// Coordinate of voxel `i` as `[batch, x, y, z]`; panics only on an index past `len()`,
    /// which is a caller bug, like slice indexing.
    pub fn coord(&self, i: usize) -> [i32; 4] {
        unpack_row(self.keys[i])
    }

    /// All coordinates as `[batch, x, y, z]`, in voxel order.
    pub fn coords(&self) -> impl ExactSizeIterator<Item = [i32; 4]> + '_ {
        self.keys.iter().map(|&k| unpack_row(k))
    }

    /// Packed keys in voxel order (see [`crate::coords`]).
    pub fn keys(&self) -> &[u64] {
        &self.keys
    }

    /// Index of the voxel at `(batch, xyz)`, if present.
    pub fn index_of(&self, batch: u32, xyz: [i32; 3]) -> Option<usize> {
        pack(batch, xyz).and_then(|key| self.index_of_key(key))
    }

    fn index_of_key(&self, key: u64) -> Option<usize> {
        let row = self.rows.get(row_of(key))? as usize;
        let (a, b) = (
            self.row_starts[row] as usize,
            self.row_starts[row + 1] as usize,
        );
        self.keys[a..b].binary_search(&key).ok().map(|i| a + i)
    }

    /// Number of `(batch, z, y)` rows.
    fn num_rows(&self) -> usize {
        self.row_starts.len() - 1
    }

    /// Range of voxel indices of the row with row key `row_key`.
    fn row_range(&self, row_key: u64) -> Option<(usize, usize)> {
        let r = self.rows.get(row_key)? as usize;
        Some((self.row_starts[r] as usize, self.row_starts[r + 1] as usize))
    }

    /// The coarser set of stride `2·s` (`floor(c / 2s)·2s`) and the strided (kernel 2,
    /// stride 2) map from this set into it.
    pub fn downsample(&self) -> Result<(CoordinateSet, KernelMap)> {
        let s = self.stride as i32;
        let coarse_stride = self
            .stride
            .checked_mul(2)
            .ok_or(GeometryError::InvalidStride {
                stride: self.stride,
                reason: "stride overflow",
            })?;
        let step = 2 * s;
        let parent = |key: u64| {
            let (b, xyz) = unpack(key);
            let p = xyz.map(|c| c.div_euclid(step) * step);
            // A parent is never farther from zero than its child, so it is always packable.
            (pack(b, p).unwrap_or(key), xyz, p)
        };
        let mut coarse_keys: Vec<u64> = self.keys.iter().map(|&k| parent(k).0).collect();
        coarse_keys.sort_unstable();
        coarse_keys.dedup();
        let coarse = CoordinateSet::from_sorted_unique_keys(coarse_keys, coarse_stride);

        const VOLUME: usize = 8;
        let mut per_offset: Vec<Vec<(u32, u32)>> = vec![Vec::new(); VOLUME];
        for (i, &key) in self.keys.iter().enumerate() {
            let (pkey, xyz, p) = parent(key);
            let d = [0, 1, 2].map(|a| ((xyz[a] - p[a]) / s) as usize);
            let k = d[0] + 2 * (d[1] + 2 * d[2]);
            let out = coarse.index_of_key(pkey).unwrap_or_default() as u32;
            per_offset[k].push((out, i as u32));
        }
        for list in &mut per_offset {
            list.sort_unstable();
        }
        let offsets = kernel_offsets(2, self.stride);
        let map = KernelMap::from_lists(
            KernelMapKind::Strided,
            2,
            self.stride,
            coarse_stride,
            self.len(),
            coarse.len(),
            offsets,
            per_offset,
        );
        Ok((coarse, map))
    }

    /// The submanifold kernel map of odd kernel size `kernel_size` (input set = output set).
    pub fn submanifold_map(&self, kernel_size: u32) -> Result<KernelMap> {
        if kernel_size.is_multiple_of(2) || kernel_size > MAX_KERNEL_SIZE {
            return Err(GeometryError::InvalidCount {
                name: "kernel_size",
                value: kernel_size as usize,
                reason: "submanifold kernels are odd and at most MAX_KERNEL_SIZE",
            });
        }
        let kk = kernel_size as usize;
        let volume = kk * kk * kk;
        let offsets = kernel_offsets(kernel_size, self.stride);
        let xs: Vec<i32> = self.keys.iter().map(|&k| key_x(k)).collect();
        let row_ids: Vec<usize> = (0..self.num_rows()).collect();

        let chunks: Vec<Vec<Vec<(u32, u32)>>> = row_ids
            .par_chunks(ROWS_PER_TASK)
            .map(|rows| {
                let mut lists: Vec<Vec<(u32, u32)>> = vec![Vec::new(); volume];
                for &r in rows {
                    self.submanifold_row(r, kk, &offsets, &xs, &mut lists);
                }
                lists
            })
            .collect();
        let mut per_offset: Vec<Vec<(u32, u32)>> = vec![Vec::new(); volume];
        for (k, list) in per_offset.iter_mut().enumerate() {
            list.reserve(chunks.iter().map(|c| c[k].len()).sum());
            for chunk in &chunks {
                list.extend_from_slice(&chunk[k]);
            }
        }
        Ok(KernelMap::from_lists(
            KernelMapKind::Submanifold,
            kernel_size,
            self.stride,
            self.stride,
            self.len(),
            self.len(),
            offsets,
            per_offset,
        ))
    }

    /// Appends the `(out, in)` pairs of every output voxel of row `r` to `lists`, by offset.
    fn submanifold_row(
        &self,
        r: usize,
        kk: usize,
        offsets: &[[i32; 3]],
        xs: &[i32],
        lists: &mut [Vec<(u32, u32)>],
    ) {
        let (a0, a1) = (self.row_starts[r] as usize, self.row_starts[r + 1] as usize);
        let (batch, [_, y, z]) = unpack(self.keys[a0]);
        for iz in 0..kk {
            for iy in 0..kk {
                let k0 = kk * (iy + kk * iz);
                let [_, dy, dz] = offsets[k0];
                // Rows outside the packable range hold no voxel.
                let Some(nkey) = pack(batch, [0, y + dy, z + dz]) else {
                    continue;
                };
                let Some((b0, b1)) = self.row_range(row_of(nkey)) else {
                    continue;
                };
                // One merge pass serves every x offset: for output voxel i, the inputs of row
                // (y+dy, z+dz) with x in [x_i − h·s, x_i + h·s] sit in a sliding window.
                let (reach, s) = (offsets[k0][0], self.stride as i32);
                let mut j0 = b0;
                for i in a0..a1 {
                    let lo = xs[i] + reach;
                    while j0 < b1 && xs[j0] < lo {
                        j0 += 1;
                    }
                    let mut j = j0;
                    while j < b1 && xs[j] <= xs[i] - reach {
                        // Coordinates are multiples of s, so the quotient is exact.
                        let ix = ((xs[j] - lo) / s) as usize;
                        lists[k0 + ix].push((i as u32, j as u32));
                        j += 1;
                    }
                }
            }
        }
    }
}

/// Kernel offsets in MinkowskiEngine's order, in stride-1 voxel units.
pub fn kernel_offsets(kernel_size: u32, stride: u32) -> Vec<[i32; 3]> {
    let kk = kernel_size as i32;
    let s = stride as i32;
    // Odd kernels are centred; even kernels (stride-2 convolutions) start at the voxel.
    let origin = if kk % 2 == 1 { kk / 2 } else { 0 };
    let mut out = Vec::with_capacity((kk * kk * kk) as usize);
    for iz in 0..kk {
        for iy in 0..kk {
            for ix in 0..kk {
                out.push([(ix - origin) * s, (iy - origin) * s, (iz - origin) * s]);
            }
        }
    }
    out
}

/// Which convolution a kernel map serves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KernelMapKind {
    /// Odd kernel, output coordinates = input coordinates.
    Submanifold,
    /// Kernel 2, stride 2: fine input, coarse output.
    Strided,
    /// Kernel 2, stride 2 transposed: coarse input, fine output.
    Transposed,
}

/// Input/output index pairs per kernel offset, stored as one CSR over offsets. Within one
/// offset, pairs are sorted by output index (then input index).
#[derive(Debug, Clone)]
pub struct KernelMap {
    kind: KernelMapKind,
    kernel_size: u32,
    in_stride: u32,
    out_stride: u32,
    num_in: usize,
    num_out: usize,
    offsets: Vec<[i32; 3]>,
    ranges: Vec<usize>,
    in_indices: Vec<u32>,
    out_indices: Vec<u32>,
}

impl KernelMap {
    #[allow(clippy::too_many_arguments)]
    fn from_lists(
        kind: KernelMapKind,
        kernel_size: u32,
        in_stride: u32,
        out_stride: u32,
        num_in: usize,
        num_out: usize,
        offsets: Vec<[i32; 3]>,
        lists: Vec<Vec<(u32, u32)>>,
    ) -> Self {
        let total = lists.iter().map(Vec::len).sum();
        let mut ranges = Vec::with_capacity(lists.len() + 1);
        let mut in_indices = Vec::with_capacity(total);
        let mut out_indices = Vec::with_capacity(total);
        ranges.push(0);
        for list in lists {
            for (o, i) in list {
                out_indices.push(o);
                in_indices.push(i);
            }
            ranges.push(in_indices.len());
        }
        Self {
            kind,
            kernel_size,
            in_stride,
            out_stride,
            num_in,
            num_out,
            offsets,
            ranges,
            in_indices,
            out_indices,
        }
    }

    /// The map of the transposed convolution: inputs and outputs swapped, re-sorted by output.
    pub fn transposed(&self) -> KernelMap {
        let lists = (0..self.volume())
            .map(|k| {
                let (ins, outs) = self.pairs(k);
                let mut list: Vec<(u32, u32)> =
                    ins.iter().zip(outs).map(|(&i, &o)| (i, o)).collect();
                list.sort_unstable();
                list
            })
            .collect();
        let kind = match self.kind {
            KernelMapKind::Strided => KernelMapKind::Transposed,
            KernelMapKind::Transposed => KernelMapKind::Strided,
            KernelMapKind::Submanifold => KernelMapKind::Submanifold,
        };
        KernelMap::from_lists(
            kind,
            self.kernel_size,
            self.out_stride,
            self.in_stride,
            self.num_out,
            self.num_in,
            self.offsets.clone(),
            lists,
        )
    }

    /// Convolution kind.
    pub fn kind(&self) -> KernelMapKind {
        self.kind
    }
    /// Kernel size `K` (kernel volume `K³`).
    pub fn kernel_size(&self) -> u32 {
        self.kernel_size
    }
    /// Number of kernel offsets, `K³`.
    pub fn volume(&self) -> usize {
        self.offsets.len()
    }
    /// Tensor stride of the input coordinates.
    pub fn in_stride(&self) -> u32 {
        self.in_stride
    }
    /// Tensor stride of the output coordinates.
    pub fn out_stride(&self) -> u32 {
        self.out_stride
    }
    /// Number of input voxels.
    pub fn num_in(&self) -> usize {
        self.num_in
    }
    /// Number of output voxels.
    pub fn num_out(&self) -> usize {
        self.num_out
    }
    /// Offset of kernel index `k` in stride-1 voxel units (of the strided map for transposed ones).
    pub fn offsets(&self) -> &[[i32; 3]] {
        &self.offsets
    }
    /// Total number of pairs over all offsets.
    pub fn num_pairs(&self) -> usize {
        self.in_indices.len()
    }
    /// `(input indices, output indices)` of kernel offset `k`; empty past the volume.
    pub fn pairs(&self, k: usize) -> (&[u32], &[u32]) {
        match (self.ranges.get(k), self.ranges.get(k + 1)) {
            (Some(&a), Some(&b)) => (&self.in_indices[a..b], &self.out_indices[a..b]),
            _ => (&[], &[]),
        }
    }
}

/// Coordinate sets at strides `1, 2, 4, …` with the strided maps between them: the shared
/// coordinate bookkeeping of a sparse U-Net (MinkUNet14 uses five levels).
#[derive(Debug, Clone)]
pub struct CoordinatePyramid {
    levels: Vec<CoordinateSet>,
    down: Vec<KernelMap>,
}

impl CoordinatePyramid {
    /// Builds `num_levels` levels from a base set (usually [`crate::voxel::Voxelization::coords`]).
    pub fn new(base: &CoordinateSet, num_levels: usize) -> Result<Self> {
        if num_levels == 0 {
            return Err(GeometryError::InvalidCount {
                name: "num_levels",
                value: 0,
                reason: "a pyramid has at least one level",
            });
        }
        let mut levels = vec![base.clone()];
        let mut down = Vec::with_capacity(num_levels - 1);
        for _ in 1..num_levels {
            let (coarse, map) = levels[levels.len() - 1].downsample()?;
            levels.push(coarse);
            down.push(map);
        }
        Ok(Self { levels, down })
    }

    /// The coordinate set of level `l` (stride `2^l` times the base stride).
    pub fn level(&self, l: usize) -> Option<&CoordinateSet> {
        self.levels.get(l)
    }

    /// Number of levels.
    pub fn num_levels(&self) -> usize {
        self.levels.len()
    }

    /// Strided map from level `l` to level `l + 1`.
    pub fn down_map(&self, l: usize) -> Option<&KernelMap> {
        self.down.get(l)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::collections::{BTreeSet, HashMap};

    /// Reference: for every output u and offset k, look `u + offset_k` up in a std HashMap.
    fn brute_force(
        input: &CoordinateSet,
        output: &CoordinateSet,
        offsets: &[[i32; 3]],
    ) -> Vec<BTreeSet<(u32, u32)>> {
        let index: HashMap<[i32; 4], usize> =
            input.coords().enumerate().map(|(i, c)| (c, i)).collect();
        offsets
            .iter()
            .map(|o| {
                output
                    .coords()
                    .enumerate()
                    .filter_map(|(u, c)| {
                        let q = [c[0], c[1] + o[0], c[2] + o[1], c[3] + o[2]];
                        index.get(&q).map(|&i| (i as u32, u as u32))
                    })
                    .collect()
            })
            .collect()
    }

    fn as_sets(map: &KernelMap) -> Vec<BTreeSet<(u32, u32)>> {
        (0..map.volume())
            .map(|k| {
                let (i, o) = map.pairs(k);
                i.iter().copied().zip(o.iter().copied()).collect()
            })
            .collect()
    }

    fn assert_sorted_by_out(map: &KernelMap) {
        for k in 0..map.volume() {
            let (i, o) = map.pairs(k);
            let pairs: Vec<(u32, u32)> = o.iter().copied().zip(i.iter().copied()).collect();
            assert!(pairs.windows(2).all(|w| w[0] < w[1]));
        }
    }

    #[test]
    fn offset_order_is_x_fastest() {
        let o = kernel_offsets(3, 2);
        assert_eq!(o.len(), 27);
        assert_eq!(o[0], [-2, -2, -2]);
        assert_eq!(o[1], [0, -2, -2]);
        assert_eq!(o[3], [-2, 0, -2]);
        assert_eq!(o[13], [0, 0, 0]);
        assert_eq!(o[26], [2, 2, 2]);
        assert_eq!(
            kernel_offsets(2, 4),
            vec![
                [0, 0, 0],
                [4, 0, 0],
                [0, 4, 0],
                [4, 4, 0],
                [0, 0, 4],
                [4, 0, 4],
                [0, 4, 4],
                [4, 4, 4]
            ]
        );
    }

    #[test]
    fn hand_computed_pair() {
        // Voxel 0 at x=0, voxel 1 at x=1: offset +x (k=14 for K=3) maps out 0 ← in 1.
        let set = CoordinateSet::from_coords(&[[0, 0, 0, 0], [0, 1, 0, 0]], 1).unwrap();
        let map = set.submanifold_map(3).unwrap();
        assert_eq!(map.pairs(14), (&[1u32][..], &[0u32][..]));
        assert_eq!(map.pairs(12), (&[0u32][..], &[1u32][..]));
        assert_eq!(map.pairs(13).0, &[0, 1]);
        assert_eq!(map.num_pairs(), 4);
    }

    #[test]
    fn negative_coordinates_downsample_with_floor() {
        let set =
            CoordinateSet::from_coords(&[[0, -1, 0, 0], [0, -2, 0, 0], [0, 1, 0, 0]], 1).unwrap();
        let (coarse, map) = set.downsample().unwrap();
        let c: Vec<[i32; 4]> = coarse.coords().collect();
        assert_eq!(c, vec![[0, -2, 0, 0], [0, 0, 0, 0]]);
        // Fine voxels sorted: x = -2 (0), -1 (1), 1 (2). x = -2 is offset 0 of parent -2;
        // x = -1 is offset i_x = 1 of parent -2, and x = 1 offset 1 of parent 0.
        assert_eq!(map.pairs(0), (&[0u32][..], &[0u32][..]));
        assert_eq!(map.pairs(1), (&[1u32, 2][..], &[0u32, 1][..]));
    }

    #[test]
    fn bad_arguments_are_errors() {
        let set = CoordinateSet::from_coords(&[[0, 0, 0, 0]], 1).unwrap();
        assert!(set.submanifold_map(2).is_err());
        assert!(set.submanifold_map(11).is_err());
        assert!(CoordinateSet::from_coords(&[[0, 1, 0, 0]], 2).is_err());
        assert!(CoordinateSet::from_coords(&[[0, 0, 0, 0]], 3).is_err());
        assert!(CoordinatePyramid::new(&set, 0).is_err());
    }

    fn coords_strategy() -> impl Strategy<Value = Vec<[i32; 4]>> {
        proptest::collection::vec(
            (0i32..2, -6i32..6, -6i32..6, -6i32..6).prop_map(|(b, x, y, z)| [b, x, y, z]),
            1..250,
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn kernel_maps_equal_brute_force(coords in coords_strategy()) {
            let base = CoordinateSet::from_coords(&coords, 1).unwrap();
            let pyramid = CoordinatePyramid::new(&base, 4).unwrap();
            for l in 0..pyramid.num_levels() {
                let set = pyramid.level(l).unwrap();
                for k in [1, 3, 5] {
                    let map = set.submanifold_map(k).unwrap();
                    prop_assert_eq!(as_sets(&map), brute_force(set, set, &kernel_offsets(k, set.stride())));
                    assert_sorted_by_out(&map);
                }
                if l + 1 < pyramid.num_levels() {
                    let coarse = pyramid.level(l + 1).unwrap();
                    let down = pyramid.down_map(l).unwrap();
                    prop_assert_eq!(as_sets(down), brute_force(set, coarse, &kernel_offsets(2, set.stride())));
                    // Every fine voxel feeds exactly one coarse voxel.
                    prop_assert_eq!(down.num_pairs(), set.len());
                    assert_sorted_by_out(down);
                    // Transposed: fine = coarse + offset, i.e. the same pairs swapped.
                    let up = down.transposed();
                    prop_assert_eq!(up.kind(), KernelMapKind::Transposed);
                    let swapped: Vec<BTreeSet<(u32, u32)>> = as_sets(down).into_iter().map(|s| s.into_iter().map(|(i, o)| (o, i)).collect()).collect();
                    prop_assert_eq!(as_sets(&up), swapped);
                    assert_sorted_by_out(&up);
                    // Coarse set equals floor(c / 2s)·2s of the fine set.
                    let step = 2 * set.stride() as i32;
                    let expect: BTreeSet<[i32; 4]> = set.coords().map(|c| [c[0], c[1].div_euclid(step) * step, c[2].div_euclid(step) * step, c[3].div_euclid(step) * step]).collect();
                    let got: BTreeSet<[i32; 4]> = coarse.coords().collect();
                    prop_assert_eq!(got, expect);
                }
            }
        }
    }
}
