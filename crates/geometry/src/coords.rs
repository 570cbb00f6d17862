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
        return Err(GeometryError::BatchOutOfRange {
            batch,
            max: BATCH_MAX,
        });
    }
    let in_range = |c: i64| (COORD_MIN as i64..=COORD_MAX as i64).contains(&c);
    if !xyz.iter().all(|&c| in_range(c)) {
        return Err(GeometryError::CoordinateOutOfRange {
            index,
            coord: xyz,
            limit: COORD_MAX as i64,
        });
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
        let slots = (capacity.max(1) * LOAD_FACTOR_INVERSE)
            .next_power_of_two()
            .max(16);
        Self {
            keys: vec![EMPTY; slots],
            values: vec![0; slots],
            shift: 64 - slots.trailing_zeros(),
            len: 0,
        }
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
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether no key is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::collections::HashMap;

    #[test]
    fn pack_roundtrip_extremes() {
        for xyz in [
            [0, 0, 0],
            [COORD_MIN, COORD_MAX, -1],
            [COORD_MAX, COORD_MIN, 1],
        ] {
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
