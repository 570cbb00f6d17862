//! Packed voxel-coordinate keys and the coordinate hash map.
//!
//! A coordinate `(batch, x, y, z)` packs into one `u64` as
//! `batch << 48 | (z + 2^15) << 32 | (y + 2^15) << 16 | (x + 2^15)`, so sorting keys sorts by
//! `(batch, z, y, x)`: voxels of one `(batch, z, y)` row are contiguous with ascending `x`,
//! which the kernel-map builder exploits. At the 5 mm voxel of SPEC §3 the range is ±163 m.

use crate::error::{GeometryError, Result};

/// Smallest representable voxel coordinate (stride-1 units).
pub const COORD_MIN: i32 = -(1 << 15);
/// Largest representable voxel coordinate (stride-1 units).
pub const COORD_MAX: i32 = (1 << 15) - 1;
/// Largest batch index; `u16::MAX` is kept free so no valid key equals the empty-slot marker.
pub const BATCH_MAX: usize = u16::MAX as usize - 1;

const OFFSET: i32 = 1 << 15;
const FIELD_MASK: u64 = 0xFFFF;

/// Packs a coordinate; `None` when it is outside `[COORD_MIN, COORD_MAX]` or the batch is too large.
#[inline]
pub fn pack(batch: u32, xyz: [i32; 3]) -> Option<u64> {
    if batch as usize > BATCH_MAX {
        return None;
    }
    let mut key = (batch as u64) << 48;
    for (axis, &c) in xyz.iter().enumerate() {
        if !(COORD_MIN..=COORD_MAX).contains(&c) {
            return None;
        }
        key |= ((c + OFFSET) as u64) << (16 * axis);
    }
    Some(key)
}

/// Packs a coordinate given as `i64`s (e.g. straight from quantisation), reporting range errors.
pub(crate) fn pack_checked(batch: usize, xyz: [i64; 3], index: usize) -> Result<u64> {
    if batch > BATCH_MAX {
        return Err(GeometryError::BatchOutOfRange { batch, max: BATCH_MAX });
    }
    let in_range = |c: i64| (COORD_MIN as i64..=COORD_MAX as i64).contains(&c);
    if !xyz.iter().all(|&c| in_range(c)) {
        return Err(GeometryError::CoordinateOutOfRange { index, coord: xyz, limit: COORD_MAX as i64 });
    }
    Ok(pack(batch as u32, [xyz[0] as i32, xyz[1] as i32, xyz[2] as i32]).unwrap_or_default())
}

/// Unpacks a key into `(batch, [x, y, z])`.
#[inline]
pub fn unpack(key: u64) -> (u32, [i32; 3]) {
    let field = |axis: u32| ((key >> (16 * axis)) & FIELD_MASK) as i32 - OFFSET;
    ((key >> 48) as u32, [field(0), field(1), field(2)])
}

/// Unpacks a key into MinkowskiEngine's coordinate row layout `[batch, x, y, z]`.
#[inline]
pub fn unpack_row(key: u64) -> [i32; 4] {
    let (b, [x, y, z]) = unpack(key);
    [b as i32, x, y, z]
}

/// The `x` field of a key.
#[inline]
pub(crate) fn key_x(key: u64) -> i32 {
    (key & FIELD_MASK) as i32 - OFFSET
}

/// The row part of a key: `(batch, z, y)` without `x`.
#[inline]
pub(crate) fn row_of(key: u64) -> u64 {
    key >> 16
}

/// Marker of an empty slot; never a valid key because the batch field of valid keys is < 0xFFFF.
const EMPTY: u64 = u64::MAX;
/// Fibonacci-hashing multiplier (2^64 / golden ratio); spreads the structured keys evenly.
const HASH_MUL: u64 = 0x9E37_79B9_7F4A_7C15;
/// Table occupancy ceiling: the table holds at least twice as many slots as keys.
const LOAD_FACTOR_INVERSE: usize = 2;

/// Open-addressing hash map from packed coordinate keys to `u32` indices (linear probing).
///
/// Built once from a key list and read many times, which is the access pattern of kernel-map
/// construction; a general-purpose `HashMap` spends most of its time in SipHash here.
#[derive(Debug, Clone)]
pub struct CoordHashMap {
    keys: Vec<u64>,
    values: Vec<u32>,
    shift: u32,
    len: usize,
}

impl CoordHashMap {
    /// An empty map sized for `capacity` keys.
    pub fn with_capacity(capacity: usize) -> Self {
        let slots = (capacity.max(1) * LOAD_FACTOR_INVERSE).next_power_of_two().max(16);
        Self { keys: vec![EMPTY; slots], values: vec![0; slots], shift: 64 - slots.trailing_zeros(), len: 0 }
    }

    #[inline]
    fn slot(&self, key: u64) -> usize {
        (key.wrapping_mul(HASH_MUL) >> self.shift) as usize
    }

    /// Inserts `key → value` unless `key` is present; returns the value now stored for `key`.
    ///
    /// The table never grows: callers size it with [`CoordHashMap::with_capacity`], and an
    /// insertion past that capacity doubles the table first.
    pub fn insert_if_absent(&mut self, key: u64, value: u32) -> u32 {
        if (self.len + 1) * LOAD_FACTOR_INVERSE > self.keys.len() {
            self.grow();
        }
        let mask = self.keys.len() - 1;
        let mut i = self.slot(key);
        loop {
            let k = self.keys[i];
            if k == key {
                return self.values[i];
            }
            if k == EMPTY {
                self.keys[i] = key;
                self.values[i] = value;
                self.len += 1;
                return value;
            }
            i = (i + 1) & mask;
        }
    }

    fn grow(&mut self) {
        let mut bigger = Self::with_capacity(self.keys.len());
        for (&k, &v) in self.keys.iter().zip(&self.values) {
            if k != EMPTY {
                bigger.insert_if_absent(k, v);
            }
        }
        *self = bigger;
    }

    /// The value stored for `key`.
    #[inline]
    pub fn get(&self, key: u64) -> Option<u32> {
        let mask = self.keys.len() - 1;
        let mut i = self.slot(key);
        loop {
            let k = self.keys[i];
            if k == key {
                return Some(self.values[i]);
            }
            if k == EMPTY {
                return None;
            }
            i = (i + 1) & mask;
        }
    }

    /// Number of keys stored.
    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.len
    }
}

/// Digit width of the radix sort in [`sorted_order`].
const RADIX_BITS: u32 = 8;

/// Indices of `keys` sorted by `(key, index)` (a stable sort by key).
///
/// Every 16-bit field of the keys is re-based to its minimum over the cloud and the fields are
/// concatenated, most significant first, in as many bits as their spans need: a rank with the
/// keys' order. Words `rank << index_bits | index` are then ordered by a stable LSD radix sort
/// over the rank bits (the points of a tabletop frame at 5 mm need about 24 bits: three passes). When rank
/// and index do not fit one word, a comparison sort of `(key, index)` pairs is used instead.
pub(crate) fn sorted_order(keys: &[u64]) -> Vec<u32> {
    let field = |k: u64, f: usize| (k >> (16 * f)) & 0xFFFF;
    let mut lo = [0xFFFFu64; 4];
    let mut hi = [0u64; 4];
    for &k in keys {
        for f in 0..4 {
            lo[f] = lo[f].min(field(k, f));
            hi[f] = hi[f].max(field(k, f));
        }
    }
    let widths: [u32; 4] = [0, 1, 2, 3].map(|f| 64 - hi[f].saturating_sub(lo[f]).leading_zeros());
    let rank_bits: u32 = widths.iter().sum();
    let index_bits = 64 - (keys.len().saturating_sub(1) as u64).leading_zeros();
    if rank_bits + index_bits > 64 {
        let mut keyed: Vec<(u64, u32)> = keys.iter().enumerate().map(|(i, &k)| (k, i as u32)).collect();
        keyed.sort_unstable();
        return keyed.into_iter().map(|(_, i)| i).collect();
    }
    let mut words: Vec<u64> = keys
        .iter()
        .enumerate()
        .map(|(i, &k)| {
            let mut rank = 0u64;
            for f in (0..4).rev() {
                rank = (rank << widths[f]) | (field(k, f) - lo[f]);
            }
            (rank << index_bits) | i as u64
        })
        .collect();
    let mut scratch = vec![0u64; words.len()];
    let mut shift = index_bits;
    while shift < index_bits + rank_bits {
        let digit = |w: u64| ((w >> shift) & ((1 << RADIX_BITS) - 1)) as usize;
        let mut starts = [0usize; 1 << RADIX_BITS];
        for &w in &words {
            starts[digit(w)] += 1;
        }
        let mut sum = 0;
        for s in starts.iter_mut() {
            (*s, sum) = (sum, sum + *s);
        }
        for &w in &words {
            let d = digit(w);
            scratch[starts[d]] = w;
            starts[d] += 1;
        }
        std::mem::swap(&mut words, &mut scratch);
        shift += RADIX_BITS;
    }
    let mask = (1u64 << index_bits) - 1;
    words.into_iter().map(|w| (w & mask) as u32).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::collections::HashMap;

    #[test]
    fn pack_roundtrip_extremes() {
        for xyz in [[0, 0, 0], [COORD_MIN, COORD_MAX, -1], [COORD_MAX, COORD_MIN, 1]] {
            let key = pack(7, xyz).unwrap();
            assert_eq!(unpack(key), (7, xyz));
            assert_eq!(key_x(key), xyz[0]);
        }
        assert!(pack(0, [COORD_MAX + 1, 0, 0]).is_none());
        assert!(pack(BATCH_MAX as u32 + 1, [0, 0, 0]).is_none());
        assert!(pack_checked(0, [0, 1 << 20, 0], 3).is_err());
    }

    #[test]
    fn key_order_is_batch_z_y_x() {
        let a = pack(0, [5, 0, 0]).unwrap();
        let b = pack(0, [-5, 1, 0]).unwrap();
        let c = pack(0, [-5, -5, 1]).unwrap();
        let d = pack(1, [-9, -9, -9]).unwrap();
        assert!(a < b && b < c && c < d);
    }

    /// Independent of both paths of `sorted_order`: a stable sort of indices by key.
    fn reference_order(keys: &[u64]) -> Vec<u32> {
        let mut order: Vec<u32> = (0..keys.len() as u32).collect();
        order.sort_by_key(|&i| keys[i as usize]);
        order
    }

    #[test]
    fn sorted_order_wide_keys_fall_back() {
        // Every field spans 16 bits: rank and index cannot share a word.
        let keys = [u64::MAX - 1, 0, 0xFFFF_0000_FFFF_0000, 0, 0x0000_FFFF_0000_FFFF, 7];
        assert_eq!(sorted_order(&keys), reference_order(&keys));
        assert_eq!(sorted_order(&[]), Vec::<u32>::new());
        assert_eq!(sorted_order(&[42]), vec![0]);
    }

    proptest! {
        #[test]
        fn sorted_order_equals_comparison_sort(
            keys in proptest::collection::vec((0u64..3, 0u64..40, 30_000u64..36_000, any::<u16>()), 0..400),
            wide in any::<bool>(),
        ) {
            let keys: Vec<u64> = keys
                .iter()
                .map(|&(b, z, y, x)| {
                    let x = if wide { x as u64 } else { x as u64 % 50 };
                    b << 48 | z << 32 | y << 16 | x
                })
                .collect();
            prop_assert_eq!(sorted_order(&keys), reference_order(&keys));
        }
    }

    proptest! {
        #[test]
        fn hash_map_matches_std(coords in proptest::collection::vec((0u32..3, -40i32..40, -40i32..40, -40i32..40), 0..400)) {
            let mut ours = CoordHashMap::with_capacity(4);
            let mut reference = HashMap::new();
            for (i, &(b, x, y, z)) in coords.iter().enumerate() {
                let key = pack(b, [x, y, z]).unwrap();
                let stored = ours.insert_if_absent(key, i as u32);
                let expected = *reference.entry(key).or_insert(i as u32);
                prop_assert_eq!(stored, expected);
            }
            prop_assert_eq!(ours.len(), reference.len());
            for (&k, &v) in &reference {
                prop_assert_eq!(ours.get(k), Some(v));
            }
            prop_assert_eq!(ours.get(pack(5, [0, 0, 0]).unwrap()), None);
        }
    }
}
