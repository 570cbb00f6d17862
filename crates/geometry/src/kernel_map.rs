//! Coordinate sets per tensor stride and kernel maps for sparse convolution, with
//! MinkowskiEngine's conventions (SPEC §3):
//!
//! - coordinates of a stride-`s` tensor are stride-1 voxel coordinates that are multiples of `s`;
//! - kernel offset index `k = i_x + K·(i_y + K·i_z)` (x fastest);
//! - odd `K` (submanifold): offset `(i − K/2)·s`; even `K` (strided): offset `i·s`, `i ∈ [0, K)`;
//! - a map lists, per offset `k`, pairs `(in, out)` meaning `out[u] += in[u + offset_k] · W[k]`;
//! - a transposed convolution uses the strided map with `in` and `out` swapped.

use rayon::prelude::*;

use crate::coords::{CoordHashMap, key_x, pack, row_of, sorted_order, unpack, unpack_row};
use crate::error::{GeometryError, Result};

/// Largest value of one 16-bit field of a packed key.
const FIELD_MAX: i64 = 0xFFFF;
/// Below this many voxels a map is built on the calling thread: waking the pool costs more.
const PARALLEL_MIN_VOXELS: usize = 2048;
/// Largest odd kernel size accepted (MinkUNet uses 5 and 3; 7³ = 343 offsets is already large).
pub const MAX_KERNEL_SIZE: u32 = 9;

/// The voxels of a sparse tensor at one tensor stride, sorted by `(batch, z, y, x)`.
#[derive(Debug, Clone)]
pub struct CoordinateSet {
    stride: u32,
    keys: Vec<u64>,
    /// Start of every `(batch, z, y)` row in `keys`, plus a final end marker.
    row_starts: Vec<u32>,
    /// Row part ([`row_of`]) of every row's keys, ascending.
    row_keys: Vec<u64>,
    /// Row part of a key → row index.
    rows: CoordHashMap,
}

impl CoordinateSet {
    /// Builds a set from keys that are already sorted ascending and unique.
    pub(crate) fn from_sorted_unique_keys(keys: Vec<u64>, stride: u32) -> Self {
        let mut row_starts = Vec::new();
        let mut row_keys = Vec::new();
        let mut rows = CoordHashMap::with_capacity(keys.len() / 2 + 1);
        for (i, &k) in keys.iter().enumerate() {
            if i == 0 || row_of(keys[i - 1]) != row_of(k) {
                rows.insert_if_absent(row_of(k), row_starts.len() as u32);
                row_starts.push(i as u32);
                row_keys.push(row_of(k));
            }
        }
        row_starts.push(keys.len() as u32);
        Self { stride, keys, row_starts, row_keys, rows }
    }

    /// Builds a set from `[batch, x, y, z]` rows (any order, duplicates merged). Every
    /// coordinate must be a multiple of `stride`, which must be a power of two.
    pub fn from_coords(coords: &[[i32; 4]], stride: u32) -> Result<Self> {
        if stride == 0 || !stride.is_power_of_two() {
            return Err(GeometryError::InvalidStride { stride, reason: "tensor strides are powers of two" });
        }
        let mut keys = Vec::with_capacity(coords.len());
        for (index, c) in coords.iter().enumerate() {
            if c[0] < 0 {
                return Err(GeometryError::BatchOutOfRange { batch: 0, max: crate::coords::BATCH_MAX });
            }
            if c[1..].iter().any(|&v| v.rem_euclid(stride as i32) != 0) {
                return Err(GeometryError::InvalidStride { stride, reason: "coordinates must be multiples of the tensor stride" });
            }
            let key = pack(c[0] as u32, [c[1], c[2], c[3]]).ok_or(GeometryError::CoordinateOutOfRange {
                index,
                coord: [c[1] as i64, c[2] as i64, c[3] as i64],
                limit: crate::coords::COORD_MAX as i64,
            })?;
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

    /// Packed keys in voxel order, ascending: `batch << 48 | (z + 2^15) << 32 | (y + 2^15) << 16 | (x + 2^15)`.
    pub fn keys(&self) -> &[u64] {
        &self.keys
    }

    /// Index of the voxel at `(batch, xyz)`, if present.
    pub fn index_of(&self, batch: u32, xyz: [i32; 3]) -> Option<usize> {
        pack(batch, xyz).and_then(|key| self.index_of_key(key))
    }

    fn index_of_key(&self, key: u64) -> Option<usize> {
        let row = self.rows.get(row_of(key))? as usize;
        let (a, b) = (self.row_starts[row] as usize, self.row_starts[row + 1] as usize);
        self.keys[a..b].binary_search(&key).ok().map(|i| a + i)
    }

    /// The coarser set of stride `2·s` (`floor(c / 2s)·2s`) and the strided (kernel 2,
    /// stride 2) map from this set into it.
    pub fn downsample(&self) -> Result<(CoordinateSet, KernelMap)> {
        let coarse_stride =
            self.stride.checked_mul(2).ok_or(GeometryError::InvalidStride { stride: self.stride, reason: "stride overflow" })?;
        let (pkeys, ks) = self.parent_keys(coarse_stride)?;
        let (coarse_keys, parent_of) = group_by_parent(&pkeys);
        let coarse = CoordinateSet::from_sorted_unique_keys(coarse_keys, coarse_stride);
        let (ranges, in_indices, out_indices) = strided_pairs(&ks, &parent_of);
        let map = KernelMap {
            kind: KernelMapKind::Strided,
            kernel_size: 2,
            in_stride: self.stride,
            out_stride: coarse_stride,
            num_in: self.len(),
            num_out: coarse.len(),
            offsets: kernel_offsets(2, self.stride),
            ranges,
            in_indices,
            out_indices,
        };
        Ok((coarse, map))
    }

    /// Parent key (at `coarse_stride`) and kernel offset of every fine voxel. Key fields are
    /// coordinates plus 2^15, so while the step divides 2^15, flooring to the step clears the
    /// fields' low bits; past that (strides of 2^15 and more) the coordinates are unpacked.
    fn parent_keys(&self, coarse_stride: u32) -> Result<(Vec<u64>, Vec<u8>)> {
        let shift = self.stride.trailing_zeros();
        if coarse_stride <= 1 << 15 {
            let low = (coarse_stride - 1) as u64;
            let mask = !(low | low << 16 | low << 32);
            let bit = |key: u64, a: u32| ((key >> (16 * a + shift)) & 1) as u8;
            return Ok(self.keys.iter().map(|&key| (key & mask, bit(key, 0) | bit(key, 1) << 1 | bit(key, 2) << 2)).unzip());
        }
        let (s, step) = (self.stride as i64, 2 * self.stride as i64);
        let mut pkeys = Vec::with_capacity(self.len());
        let mut ks = Vec::with_capacity(self.len());
        for &key in &self.keys {
            let (b, xyz) = unpack(key);
            let p = xyz.map(|c| (c as i64).div_euclid(step) * step);
            let d = [0, 1, 2].map(|a| ((xyz[a] as i64 - p[a]) / s) as u8);
            // Only a coordinate below −2^15 floors out of the packable range.
            let packed = p.map(|c| i32::try_from(c).ok());
            let Some(pkey) = (match packed {
                [Some(x), Some(y), Some(z)] => pack(b, [x, y, z]),
                _ => None,
            }) else {
                return Err(GeometryError::InvalidStride {
                    stride: coarse_stride,
                    reason: "a coarser coordinate leaves the packable range",
                });
            };
            pkeys.push(pkey);
            ks.push(d[0] | d[1] << 1 | d[2] << 2);
        }
        Ok((pkeys, ks))
    }

    /// The submanifold kernel map of odd kernel size `kernel_size` (input set = output set).
    ///
    /// Offsets `k` and `V − 1 − k` are mirror images (`d` and `−d`), and adding a constant
    /// to every coordinate of a batch keeps the voxel order, so the pairs of `−d` are those of
    /// `d` swapped, in the same order; the centre offset is the identity. Only the offsets
    /// below the centre are searched: a counting pass sizes every offset, then a second pass
    /// writes each pair and its mirror straight into the final arrays (no per-offset lists,
    /// no concatenation).
    pub fn submanifold_map(&self, kernel_size: u32) -> Result<KernelMap> {
        if kernel_size.is_multiple_of(2) || kernel_size > MAX_KERNEL_SIZE {
            return Err(GeometryError::InvalidCount {
                name: "kernel_size",
                value: kernel_size as usize,
                reason: "submanifold kernels are odd and at most MAX_KERNEL_SIZE",
            });
        }
        let search = SubmanifoldSearch::new(self, kernel_size);
        let ranges = search.ranges(self);
        let (in_indices, out_indices) = search.write_pairs(self, &ranges);
        Ok(KernelMap {
            kind: KernelMapKind::Submanifold,
            kernel_size,
            in_stride: self.stride,
            out_stride: self.stride,
            num_in: self.len(),
            num_out: self.len(),
            offsets: search.offsets,
            ranges,
            in_indices,
            out_indices,
        })
    }

    /// Calls `emit(i_x, out, in)` for every pair of the offsets `K·g + i_x`, `i_x < nx`, of
    /// neighbour-row group `g`, in ascending output order (hence, per offset, ascending input
    /// order too).
    #[inline]
    fn merge_neighbour_row<F: FnMut(usize, u32, u32)>(
        &self,
        g: usize,
        nx: usize,
        kk: usize,
        offsets: &[[i32; 3]],
        xs: &[i32],
        mut emit: F,
    ) {
        if nx == 0 {
            return;
        }
        let [reach, dy, dz] = offsets[kk * g];
        // Strides are powers of two and coordinates multiples of the stride: x differences
        // divide exactly by a shift.
        let shift = self.stride.trailing_zeros();
        let top = reach + ((nx as i32 - 1) << shift);
        let (dy, dz) = (dy as i64, dz as i64);
        let field = 0..=FIELD_MAX;
        let rows = &self.row_keys;
        // Adding (dy, dz) keeps the row order, so the neighbour rows are found by walking the
        // sorted row keys once, not by hashing.
        let mut q = 0;
        for (r, &row_key) in rows.iter().enumerate() {
            let ny = (row_key & FIELD_MAX as u64) as i64 + dy;
            let nz = ((row_key >> 16) & FIELD_MAX as u64) as i64 + dz;
            // Rows outside the packable range hold no voxel.
            if !field.contains(&ny) || !field.contains(&nz) {
                continue;
            }
            let target = (row_key & !0xFFFF_FFFF) | ((nz as u64) << 16) | ny as u64;
            while q < rows.len() && rows[q] < target {
                q += 1;
            }
            if q == rows.len() {
                break;
            }
            if rows[q] != target {
                continue;
            }
            let (a0, a1) = (self.row_starts[r] as usize, self.row_starts[r + 1] as usize);
            let (b0, b1) = (self.row_starts[q] as usize, self.row_starts[q + 1] as usize);
            // One merge pass serves every x offset: for output voxel i, the inputs of the
            // neighbour row with x in [x_i + reach, x_i + top] sit in a sliding window.
            let mut j0 = b0;
            for i in a0..a1 {
                let lo = xs[i] + reach;
                let hi = xs[i] + top;
                while j0 < b1 && xs[j0] < lo {
                    j0 += 1;
                }
                let mut j = j0;
                while j < b1 && xs[j] <= hi {
                    emit(((xs[j] - lo) >> shift) as usize, i as u32, j as u32);
                    j += 1;
                }
            }
        }
    }
}

/// Fine voxels grouped by parent: the coarse keys, ascending, and the index of each fine
/// voxel's parent among them (sorted by parent, consecutive runs are one coarse voxel each).
fn group_by_parent(pkeys: &[u64]) -> (Vec<u64>, Vec<u32>) {
    let order = sorted_order(pkeys);
    let mut coarse_keys: Vec<u64> = Vec::new();
    let mut parent_of = vec![0u32; pkeys.len()];
    for &i in &order {
        let pkey = pkeys[i as usize];
        if coarse_keys.last() != Some(&pkey) {
            coarse_keys.push(pkey);
        }
        parent_of[i as usize] = (coarse_keys.len() - 1) as u32;
    }
    (coarse_keys, parent_of)
}

/// The strided map's `(ranges, in, out)` from each fine voxel's offset `ks` and parent, by a
/// counting sort by offset. Within one offset the fine voxel is parent + offset, so visiting
/// fine voxels in order visits their parents in order: every offset comes out sorted by
/// output without a sort.
fn strided_pairs(ks: &[u8], parent_of: &[u32]) -> (Vec<usize>, Vec<u32>, Vec<u32>) {
    const VOLUME: usize = 8;
    let mut ranges = vec![0usize; VOLUME + 1];
    for &k in ks {
        ranges[k as usize + 1] += 1;
    }
    for k in 0..VOLUME {
        ranges[k + 1] += ranges[k];
    }
    let mut cursor: [usize; VOLUME] = [0, 1, 2, 3, 4, 5, 6, 7].map(|k| ranges[k]);
    let mut in_indices = vec![0u32; ks.len()];
    let mut out_indices = vec![0u32; ks.len()];
    for (i, (&k, &out)) in ks.iter().zip(parent_of).enumerate() {
        let slot = &mut cursor[k as usize];
        in_indices[*slot] = i as u32;
        out_indices[*slot] = out;
        *slot += 1;
    }
    (ranges, in_indices, out_indices)
}

/// What the two passes of a submanifold map share: the kernel's shape, its offsets, the
/// searched offsets and the voxels' x coordinates.
struct SubmanifoldSearch {
    /// Kernel size K.
    kk: usize,
    /// K³ offsets.
    volume: usize,
    /// The identity offset, V / 2.
    centre: usize,
    /// Group g = i_y + K·i_z is one neighbour row; it holds the offsets K·g .. K·g + K (one
    /// per i_x). The groups below the centre group are searched in full, the centre group
    /// for i_x < K/2; all other offsets are mirrors or the centre.
    centre_group: usize,
    offsets: Vec<[i32; 3]>,
    xs: Vec<i32>,
    /// (group, searched i_x count) of every searched group.
    searched: Vec<(usize, usize)>,
    parallel: bool,
}

impl SubmanifoldSearch {
    fn new(set: &CoordinateSet, kernel_size: u32) -> Self {
        let kk = kernel_size as usize;
        let volume = kk * kk * kk;
        let centre = volume / 2;
        let centre_group = centre / kk;
        SubmanifoldSearch {
            kk,
            volume,
            centre,
            centre_group,
            offsets: kernel_offsets(kernel_size, set.stride),
            xs: set.keys.iter().map(|&k| key_x(k)).collect(),
            searched: (0..=centre_group).map(|g| (g, if g == centre_group { kk / 2 } else { kk })).collect(),
            parallel: set.len() >= PARALLEL_MIN_VOXELS,
        }
    }

    /// Counting pass: the start of every offset's pairs, plus the total.
    fn ranges(&self, set: &CoordinateSet) -> Vec<usize> {
        let (kk, volume) = (self.kk, self.volume);
        let count_group = |&(g, nx): &(usize, usize)| {
            let mut count = vec![0usize; nx];
            set.merge_neighbour_row(g, nx, kk, &self.offsets, &self.xs, |ix, _, _| count[ix] += 1);
            count
        };
        let counts: Vec<Vec<usize>> = if self.parallel {
            self.searched.par_iter().map(count_group).collect()
        } else {
            self.searched.iter().map(count_group).collect()
        };
        let mut sizes = vec![0usize; volume];
        for (&(g, _), count) in self.searched.iter().zip(&counts) {
            for (ix, &n) in count.iter().enumerate() {
                sizes[kk * g + ix] = n;
                sizes[volume - 1 - (kk * g + ix)] = n;
            }
        }
        sizes[self.centre] = set.len();
        let mut ranges = Vec::with_capacity(volume + 1);
        ranges.push(0);
        for n in sizes {
            ranges.push(ranges[ranges.len() - 1] + n);
        }
        ranges
    }

    /// Writing pass: every searched pair and its mirror, and the centre's identity, into
    /// `(in, out)` arrays laid out by `ranges`.
    fn write_pairs(&self, set: &CoordinateSet, ranges: &[usize]) -> (Vec<u32>, Vec<u32>) {
        let (kk, volume, centre_group) = (self.kk, self.volume, self.centre_group);
        let total = ranges[volume];
        let mut in_indices = vec![0u32; total];
        let mut out_indices = vec![0u32; total];

        // Disjoint pieces: groups 0 .. centre_group, then the centre group split at the centre
        // offset into (below, centre, above), then the remaining groups. The mirror of group
        // g < centre_group is group K² − 1 − g, i.e. piece K² + 1 − g; the mirror of the lower
        // centre piece (centre_group) is the upper one (centre_group + 2), by the same formula.
        let mut bounds: Vec<usize> = (0..=centre_group).map(|g| ranges[kk * g]).collect();
        bounds.extend([ranges[self.centre], ranges[self.centre + 1]]);
        bounds.extend((centre_group + 1..=kk * kk).map(|g| ranges[kk * g]));
        let mut in_pieces = split_at_bounds(&mut in_indices, &bounds);
        let mut out_pieces = split_at_bounds(&mut out_indices, &bounds);
        let mut tasks = Vec::with_capacity(self.searched.len());
        for &(g, nx) in &self.searched {
            let mirror = kk * kk + 1 - g;
            let pieces = (in_pieces[g].take(), out_pieces[g].take(), in_pieces[mirror].take(), out_pieces[mirror].take());
            if let (Some(own_in), Some(own_out), Some(mir_in), Some(mir_out)) = pieces {
                tasks.push((g, nx, own_in, own_out, mir_in, mir_out));
            }
        }
        if let (Some(ids_in), Some(ids_out)) = (in_pieces[centre_group + 1].take(), out_pieces[centre_group + 1].take()) {
            for (v, (a, b)) in ids_in.iter_mut().zip(ids_out.iter_mut()).enumerate() {
                (*a, *b) = (v as u32, v as u32);
            }
        }
        let write_group = |(g, nx, own_in, own_out, mir_in, mir_out): WriteTask| {
            // Write cursors, relative to the piece starts: offset K·g + i_x in the own
            // piece, its mirror V − 1 − K·g − i_x in the mirror piece.
            let own_start = ranges[kk * g];
            let mir_start = ranges[volume - kk * g - nx];
            let mut own: Vec<usize> = (0..nx).map(|ix| ranges[kk * g + ix] - own_start).collect();
            let mut mir: Vec<usize> = (0..nx).map(|ix| ranges[volume - 1 - kk * g - ix] - mir_start).collect();
            // The counting pass ran the same deterministic merge, so every cursor stays
            // inside its offset's range.
            set.merge_neighbour_row(g, nx, kk, &self.offsets, &self.xs, |ix, i, j| {
                own_in[own[ix]] = j;
                own_out[own[ix]] = i;
                own[ix] += 1;
                mir_in[mir[ix]] = i;
                mir_out[mir[ix]] = j;
                mir[ix] += 1;
            });
        };
        if self.parallel {
            tasks.into_par_iter().for_each(write_group);
        } else {
            tasks.into_iter().for_each(write_group);
        }
        (in_indices, out_indices)
    }
}

/// One neighbour-row group's write job: group, searched `i_x` count, `(in, out)` pieces of its
/// own offsets and of their mirrors.
type WriteTask<'a> = (usize, usize, &'a mut [u32], &'a mut [u32], &'a mut [u32], &'a mut [u32]);

/// Splits `data` at the ascending absolute positions `bounds` (first 0, last `data.len()`)
/// into `bounds.len() − 1` consecutive pieces.
fn split_at_bounds<'a>(data: &'a mut [u32], bounds: &[usize]) -> Vec<Option<&'a mut [u32]>> {
    let mut pieces = Vec::with_capacity(bounds.len().saturating_sub(1));
    let mut rest = data;
    for w in bounds.windows(2) {
        let (piece, tail) = std::mem::take(&mut rest).split_at_mut(w[1] - w[0]);
        pieces.push(Some(piece));
        rest = tail;
    }
    pieces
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
/// offset, pairs are sorted by output index, and input indices increase with them.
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
    /// The map of the transposed convolution: inputs and outputs swapped, sorted by output.
    ///
    /// Every map built here lists, within one offset, pairs with increasing outputs *and*
    /// increasing inputs (input = output + offset keeps the voxel order), so the swap is
    /// already sorted; an offset that is not (which no constructor produces) is re-sorted.
    pub fn transposed(&self) -> KernelMap {
        let mut in_indices = self.out_indices.clone();
        let mut out_indices = self.in_indices.clone();
        for k in 0..self.volume() {
            let (a, b) = (self.ranges[k], self.ranges[k + 1]);
            if !out_indices[a..b].windows(2).all(|w| w[0] < w[1]) {
                let mut list: Vec<(u32, u32)> = out_indices[a..b].iter().copied().zip(in_indices[a..b].iter().copied()).collect();
                list.sort_unstable();
                for (n, (o, i)) in list.into_iter().enumerate() {
                    out_indices[a + n] = o;
                    in_indices[a + n] = i;
                }
            }
        }
        let kind = match self.kind {
            KernelMapKind::Strided => KernelMapKind::Transposed,
            KernelMapKind::Transposed => KernelMapKind::Strided,
            KernelMapKind::Submanifold => KernelMapKind::Submanifold,
        };
        KernelMap {
            kind,
            kernel_size: self.kernel_size,
            in_stride: self.out_stride,
            out_stride: self.in_stride,
            num_in: self.num_out,
            num_out: self.num_in,
            offsets: self.offsets.clone(),
            ranges: self.ranges.clone(),
            in_indices,
            out_indices,
        }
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
            return Err(GeometryError::InvalidCount { name: "num_levels", value: 0, reason: "a pyramid has at least one level" });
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
    fn brute_force(input: &CoordinateSet, output: &CoordinateSet, offsets: &[[i32; 3]]) -> Vec<BTreeSet<(u32, u32)>> {
        let index: HashMap<[i32; 4], usize> = input.coords().enumerate().map(|(i, c)| (c, i)).collect();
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
            // The invariant `transposed` relies on: inputs increase with outputs.
            assert!(i.windows(2).all(|w| w[0] < w[1]));
        }
    }

    #[test]
    fn submanifold_mirror_offsets_are_swapped_pairs() {
        // Counting pass + mirrored write: offset V−1−k holds offset k's pairs swapped, the
        // centre is the identity, and offset sizes add up.
        let coords: Vec<[i32; 4]> = (0..60).map(|n| [n % 2, (n * 7) % 11 - 5, (n * 5) % 9 - 4, (n * 3) % 7 - 3]).collect();
        let set = CoordinateSet::from_coords(&coords, 1).unwrap();
        for kernel in [1, 3, 5, 7, 9] {
            let map = set.submanifold_map(kernel).unwrap();
            let v = map.volume();
            assert_eq!(map.pairs(v / 2).0, map.pairs(v / 2).1);
            assert_eq!(map.pairs(v / 2).0.len(), set.len());
            for k in 0..v {
                let (i, o) = map.pairs(k);
                let (mi, mo) = map.pairs(v - 1 - k);
                assert_eq!((i, o), (mo, mi));
            }
            let total: usize = (0..v).map(|k| map.pairs(k).0.len()).sum();
            assert_eq!(total, map.num_pairs());
            assert_eq!(as_sets(&map), brute_force(&set, &set, &kernel_offsets(kernel, 1)));
        }
    }

    #[test]
    fn parallel_build_equals_brute_force() {
        // Above PARALLEL_MIN_VOXELS the passes run on the pool; two batches, a shell-like
        // surface so rows hold runs and gaps.
        let mut coords = Vec::new();
        for b in 0..2 {
            for z in -14..14 {
                for y in -14..14 {
                    for x in -14i32..14 {
                        let r2 = x * x + y * y + z * z;
                        if (100..150).contains(&r2) && (x + y + b) % 5 != 0 {
                            coords.push([b, x, y, z]);
                        }
                    }
                }
            }
        }
        let set = CoordinateSet::from_coords(&coords, 1).unwrap();
        assert!(set.len() >= PARALLEL_MIN_VOXELS);
        assert_submanifold_maps_match_brute_force(&set);
    }

    fn assert_submanifold_maps_match_brute_force(set: &CoordinateSet) {
        for kernel in [3, 5] {
            let map = set.submanifold_map(kernel).unwrap();
            assert_eq!(as_sets(&map), brute_force(set, set, &kernel_offsets(kernel, 1)));
            assert_sorted_by_out(&map);
        }
    }

    #[test]
    fn submanifold_map_at_the_coordinate_limits() {
        use crate::coords::{COORD_MAX, COORD_MIN};
        let coords = [
            [0, COORD_MIN, COORD_MIN, COORD_MIN],
            [0, COORD_MIN + 1, COORD_MIN, COORD_MIN],
            [0, COORD_MAX, COORD_MAX, COORD_MAX],
            [0, COORD_MAX - 1, COORD_MAX - 2, COORD_MAX],
            [3, COORD_MAX, COORD_MAX, COORD_MAX],
        ];
        let set = CoordinateSet::from_coords(&coords, 1).unwrap();
        assert_submanifold_maps_match_brute_force(&set);
    }

    #[test]
    fn empty_set_has_empty_maps() {
        let set = CoordinateSet::from_coords(&[], 1).unwrap();
        let map = set.submanifold_map(5).unwrap();
        assert_eq!((map.volume(), map.num_pairs()), (125, 0));
        let (coarse, down) = set.downsample().unwrap();
        assert!(coarse.is_empty());
        assert_eq!((down.volume(), down.num_pairs()), (8, 0));
        assert_eq!(down.transposed().num_pairs(), 0);
    }

    #[test]
    fn transposed_resorts_an_unsorted_offset() {
        // No constructor yields such a map; `transposed` still sorts it by output.
        let map = KernelMap {
            kind: KernelMapKind::Strided,
            kernel_size: 2,
            in_stride: 1,
            out_stride: 2,
            num_in: 3,
            num_out: 2,
            offsets: kernel_offsets(2, 1),
            ranges: vec![0, 3, 3, 3, 3, 3, 3, 3, 3],
            in_indices: vec![2, 0, 1],
            out_indices: vec![0, 1, 1],
        };
        let up = map.transposed();
        assert_eq!(up.kind(), KernelMapKind::Transposed);
        assert_eq!((up.num_in(), up.num_out()), (2, 3));
        assert_eq!(up.pairs(0), (&[1u32, 1, 0][..], &[0u32, 1, 2][..]));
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
        assert_eq!(kernel_offsets(2, 4), vec![[0, 0, 0], [4, 0, 0], [0, 4, 0], [4, 4, 0], [0, 0, 4], [4, 0, 4], [0, 4, 4], [4, 4, 4]]);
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
        let set = CoordinateSet::from_coords(&[[0, -1, 0, 0], [0, -2, 0, 0], [0, 1, 0, 0]], 1).unwrap();
        let (coarse, map) = set.downsample().unwrap();
        let c: Vec<[i32; 4]> = coarse.coords().collect();
        assert_eq!(c, vec![[0, -2, 0, 0], [0, 0, 0, 0]]);
        // Fine voxels sorted: x = -2 (0), -1 (1), 1 (2). x = -2 is offset 0 of parent -2;
        // x = -1 is offset i_x = 1 of parent -2, and x = 1 offset 1 of parent 0.
        assert_eq!(map.pairs(0), (&[0u32][..], &[0u32][..]));
        assert_eq!(map.pairs(1), (&[1u32, 2][..], &[0u32, 1][..]));
    }

    #[test]
    fn downsample_at_huge_strides() {
        // Stride 2^14 → 2^15 takes the bit-mask path, 2^15 → 2^16 the unpacking one.
        let coords = [[0, -(1 << 15), 0, 1 << 14], [0, 1 << 14, -(1 << 14), 0]];
        let set = CoordinateSet::from_coords(&coords, 1 << 14).unwrap();
        let (coarse, down) = set.downsample().unwrap();
        let c: Vec<[i32; 4]> = coarse.coords().collect();
        assert_eq!(c, vec![[0, 0, -(1 << 15), 0], [0, -(1 << 15), 0, 0]]);
        assert_eq!(as_sets(&down), brute_force(&set, &coarse, &kernel_offsets(2, 1 << 14)));
        let origin = CoordinateSet::from_coords(&[[1, 0, 0, 0]], 1 << 15).unwrap();
        let (coarse, down) = origin.downsample().unwrap();
        assert_eq!(coarse.coords().collect::<Vec<_>>(), vec![[1, 0, 0, 0]]);
        assert_eq!(down.pairs(0), (&[0u32][..], &[0u32][..]));
        // −2^15 floors to −2^16, which no key can hold: an error, not a wrong parent.
        let low = CoordinateSet::from_coords(&[[0, -(1 << 15), 0, 0]], 1 << 15).unwrap();
        assert!(matches!(low.downsample(), Err(GeometryError::InvalidStride { .. })));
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
        proptest::collection::vec((0i32..2, -6i32..6, -6i32..6, -6i32..6).prop_map(|(b, x, y, z)| [b, x, y, z]), 1..250)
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
