//! Fixed-radius neighbour search on a uniform grid of cell edge = radius.
//!
//! Points are sorted by cell key `(z, y, x)`, so the three cells `x−1, x, x+1` of one `(y, z)`
//! row are one contiguous slice: a query scans nine slices of a structure-of-arrays copy,
//! with no allocation and no tree descent. For the many same-radius queries of normal
//! estimation this beats a kd-tree several times over.

use crate::Point;
use crate::coords::{COORD_MIN, CoordHashMap, pack};
use crate::error::{GeometryError, Result, check_cloud, check_positive};

/// Cells along one axis must fit the 16-bit fields of a packed key.
const MAX_CELLS_PER_AXIS: f64 = 65_000.0;

/// Uniform grid over a cloud for queries of one fixed radius.
#[derive(Debug, Clone)]
pub struct RadiusGrid {
    radius: f32,
    origin: [f64; 3],
    xs: Vec<f32>,
    ys: Vec<f32>,
    zs: Vec<f32>,
    original: Vec<u32>,
    /// Cell key → `(start, end)` slice into the sorted arrays.
    cells: CoordHashMap,
    cell_ranges: Vec<(u32, u32)>,
}

impl RadiusGrid {
    /// Builds the grid; the cloud must be non-empty and finite, the radius positive and not so
    /// small that the cloud spans more than 65 000 cells on an axis.
    pub fn new(points: &[Point], radius: f32) -> Result<Self> {
        let (lo, _) = grid_bounds(points, "indexed cloud", radius, 0.0)?;
        let mut grid = Self {
            radius,
            origin: lo,
            xs: Vec::new(),
            ys: Vec::new(),
            zs: Vec::new(),
            original: Vec::new(),
            cells: CoordHashMap::with_capacity(points.len()),
            cell_ranges: Vec::new(),
        };
        let mut keyed: Vec<(u64, u32)> =
            points.iter().enumerate().map(|(i, p)| (grid.cell_key(&grid.cell_of(p)).unwrap_or_default(), i as u32)).collect();
        keyed.sort_unstable();
        for (n, &(key, i)) in keyed.iter().enumerate() {
            if n == 0 || keyed[n - 1].0 != key {
                grid.cells.insert_if_absent(key, grid.cell_ranges.len() as u32);
                grid.cell_ranges.push((n as u32, n as u32));
            }
            if let Some(last) = grid.cell_ranges.last_mut() {
                last.1 = n as u32 + 1;
            }
            let p = points[i as usize];
            grid.xs.push(p[0]);
            grid.ys.push(p[1]);
            grid.zs.push(p[2]);
            grid.original.push(i);
        }
        Ok(grid)
    }

    fn cell_of(&self, p: &Point) -> [i64; 3] {
        [0, 1, 2].map(|a| ((p[a] as f64 - self.origin[a]) / self.radius as f64).floor() as i64)
    }

    fn cell_key(&self, c: &[i64; 3]) -> Option<u64> {
        packed_cell(c)
    }

    fn range(&self, c: [i64; 3]) -> Option<(u32, u32)> {
        let key = self.cell_key(&c)?;
        self.cells.get(key).map(|r| self.cell_ranges[r as usize])
    }

    /// Calls `visit(original_index, point, dist_sq)` for every point with `|p − q| ≤ radius`, in
    /// grid order. Non-finite queries visit nothing.
    #[inline]
    pub fn visit<F: FnMut(u32, Point, f32)>(&self, q: &Point, mut visit: F) {
        if !q.iter().all(|v| v.is_finite()) {
            return;
        }
        let r2 = self.radius * self.radius;
        let c = self.cell_of(q);
        for dz in -1..=1 {
            for dy in -1..=1 {
                let row = |dx: i64| self.range([c[0] + dx, c[1] + dy, c[2] + dz]);
                // The row's three cells are adjacent in sorted order: one contiguous slice.
                let start = row(-1).or_else(|| row(0)).or_else(|| row(1));
                let end = row(1).or_else(|| row(0)).or_else(|| row(-1));
                let (Some((s, _)), Some((_, e))) = (start, end) else {
                    continue;
                };
                for i in s as usize..e as usize {
                    let (dx, dy, dz) = (self.xs[i] - q[0], self.ys[i] - q[1], self.zs[i] - q[2]);
                    let d2 = dx * dx + dy * dy + dz * dz;
                    if d2 <= r2 {
                        visit(self.original[i], [self.xs[i], self.ys[i], self.zs[i]], d2);
                    }
                }
            }
        }
    }
}

/// The axis-aligned bounds of `points`, grown by `pad` on every side.
fn bounds(points: &[Point], pad: f64) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a] as f64 - pad);
            hi[a] = hi[a].max(p[a] as f64 + pad);
        }
    }
    (lo, hi)
}

/// The bounds of `points` (the cloud `what`, finite) padded by `pad`, for a grid of cell
/// edge `radius` (positive, and not so small that the bounds span over 65 000 cells on an axis).
fn grid_bounds(points: &[Point], what: &'static str, radius: f32, pad: f64) -> Result<([f64; 3], [f64; 3])> {
    check_cloud(points, what)?;
    check_positive("radius", radius as f64)?;
    let (lo, hi) = bounds(points, pad);
    if (0..3).any(|a| (hi[a] - lo[a]) / radius as f64 > MAX_CELLS_PER_AXIS) {
        return Err(GeometryError::InvalidParameter {
            name: "radius",
            value: radius as f64,
            reason: "too small for the points' extent (over 65 000 cells per axis)",
        });
    }
    Ok((lo, hi))
}

/// The packed key of a non-negative cell index (cells counted from a grid's origin).
fn packed_cell(c: &[i64; 3]) -> Option<u64> {
    let field = |v: i64| i32::try_from(v + COORD_MIN as i64).ok();
    pack(0, [field(c[0])?, field(c[1])?, field(c[2])?])
}

/// Calls `visit(query_index, cloud_index, dist_sq)` for every pair with `|c − q| ≤ radius`,
/// in cloud order. Made for a few queries against a large cloud (a frame's 300 000 points)
/// that is searched once: each query goes into the 27 cells around its own, so a cloud point
/// costs one lookup, and no structure over the cloud is built. Non-finite cloud points are
/// skipped; the queries must be finite, the radius positive and not so small that the
/// queries span more than 65 000 cells on an axis. [`NearQueries`] is the same search for a
/// cloud taken in chunks (on several threads).
pub fn visit_near_queries<F: FnMut(u32, u32, f32)>(queries: &[Point], cloud: &[Point], radius: f32, visit: F) -> Result<()> {
    if queries.is_empty() {
        return Ok(());
    }
    NearQueries::new(queries, radius)?.visit(cloud, 0, visit);
    Ok(())
}

/// The grid of [`visit_near_queries`]: built once over the queries, then searched by chunks of
/// a cloud, each with its own visitor.
#[derive(Debug, Clone)]
pub struct NearQueries<'a> {
    queries: &'a [Point],
    radius: f32,
    /// Cells per axis over the queries' bounds grown by (a hair over) the radius: a cloud
    /// point outside them is farther than the radius from every query.
    dims: [u64; 3],
    /// `(cell key, query)`, sorted: each cell's queries are one slice.
    keyed: Vec<(u64, u32)>,
    cells: QueryCells,
    ranges: Vec<(u32, u32)>,
}

/// A cell → its index into `ranges`, and how a point finds its cell.
#[derive(Debug, Clone)]
enum QueryCells {
    /// One slot per cell of the bounds ([`NO_QUERIES`] where none), keyed by the row-major
    /// index: a cloud point costs one array read, its cell found in f32 for a block of points
    /// at once. Cells are 0.1 % over the radius and the bounds padded by 1.01 radii: with at
    /// most [`DENSE_MAX_CELLS_PER_AXIS`] cells an axis, f32's rounding (at most 2.5e-4 of a
    /// cell there) keeps two points within the radius at most one cell apart, and a cloud
    /// point within the radius of a query inside the bounds.
    Dense { lo: [f32; 3], cells_per_m: f32, slots: Vec<u32> },
    /// Larger bounds: cells a hair over the radius from `lo` in f64, keyed by the packed
    /// cell.
    Hashed { lo: [f64; 3], cells_per_m: f64, map: CoordHashMap },
}

/// The largest dense table (4 MiB of slots); the queries of a frame's seeds span a few
/// hundred thousand 1 cm cells at most.
const DENSE_MAX_CELLS: u64 = 1 << 20;
/// The most cells on one axis of a dense table, where f32's rounding stays within the cells'
/// margin (see [`QueryCells::Dense`]).
const DENSE_MAX_CELLS_PER_AXIS: u64 = 2048;
/// A dense cell's edge over the radius, and the dense bounds' padding in radii.
const DENSE_CELL_MARGIN: f32 = 1e-3;
const DENSE_PAD_RADII: f32 = 1.01;
/// A dense slot of a cell no query is near.
const NO_QUERIES: u32 = u32::MAX;
/// Cloud points whose cells are found in one vectorised loop.
const NEAR_BLOCK: usize = 64;
/// A block's cell for a point outside the bounds (or not finite).
const OUTSIDE_BOUNDS: u32 = u32::MAX;

/// The dense table's cell of `p` along each axis, in f32 (the same function for the queries
/// and, vectorised, for the cloud).
#[inline(always)]
fn dense_cell(p: &Point, lo: &[f32; 3], cells_per_m: f32) -> [f32; 3] {
    [0, 1, 2].map(|a| ((p[a] - lo[a]) * cells_per_m).floor())
}

impl<'a> NearQueries<'a> {
    /// The grid over `queries` (finite) for `radius` (positive, and not so small that the
    /// queries span over 65 000 cells on an axis).
    pub fn new(queries: &'a [Point], radius: f32) -> Result<Self> {
        let (lo, hi) = grid_bounds(queries, "queries", radius, radius as f64)?;
        let cells = Self::dense_cells(&lo, &hi, radius).unwrap_or_else(|| QueryCells::Hashed {
            lo,
            cells_per_m: (1.0 - 1e-6) / radius as f64,
            map: CoordHashMap::with_capacity(queries.len() * 27),
        });
        let dims = match &cells {
            QueryCells::Dense { lo: dense_lo, cells_per_m, .. } => {
                // The padded upper bound's cell, plus one.
                let top = [0, 1, 2].map(|a| (hi[a] - radius as f64 + (DENSE_PAD_RADII * radius) as f64) as f32);
                dense_cell(&top, dense_lo, *cells_per_m).map(|c| c as u64 + 1)
            }
            // A point at `hi` falls in the last cell; the bounds span at most 65 000 cells.
            QueryCells::Hashed { cells_per_m, .. } => [0, 1, 2].map(|a| ((hi[a] - lo[a]) * cells_per_m).floor() as u64 + 1),
        };
        let mut grid = Self { queries, radius, dims, keyed: Vec::with_capacity(queries.len() * 27), cells, ranges: Vec::new() };
        if let QueryCells::Dense { slots, .. } = &mut grid.cells {
            *slots = vec![NO_QUERIES; dims.iter().product::<u64>() as usize];
        }
        for (i, q) in queries.iter().enumerate() {
            let c = grid.cell(q);
            for dz in -1..=1 {
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        if let Some(k) = grid.key(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                            grid.keyed.push((k, i as u32));
                        }
                    }
                }
            }
        }
        grid.keyed.sort_unstable();
        grid.keyed.dedup();
        for (n, &(key, _)) in grid.keyed.iter().enumerate() {
            if n == 0 || grid.keyed[n - 1].0 != key {
                let range = grid.ranges.len() as u32;
                match &mut grid.cells {
                    QueryCells::Dense { slots, .. } => slots[key as usize] = range,
                    QueryCells::Hashed { map, .. } => {
                        map.insert_if_absent(key, range);
                    }
                }
                grid.ranges.push((n as u32, n as u32));
            }
            if let Some(last) = grid.ranges.last_mut() {
                last.1 = n as u32 + 1;
            }
        }
        Ok(grid)
    }

    /// A dense table's frame (its slots still empty) when the queries' bounds `lo..hi`
    /// (padded by `radius`) fit one.
    fn dense_cells(lo: &[f64; 3], hi: &[f64; 3], radius: f32) -> Option<QueryCells> {
        let pad = (DENSE_PAD_RADII - 1.0) as f64 * radius as f64;
        let lo = [0, 1, 2].map(|a| (lo[a] - pad) as f32);
        let cells_per_m = (1.0 - DENSE_CELL_MARGIN) / radius;
        let per_axis = [0, 1, 2].map(|a| (((hi[a] + pad) as f32 - lo[a]) * cells_per_m).floor() as u64 + 2);
        let fits = per_axis.iter().all(|&n| n <= DENSE_MAX_CELLS_PER_AXIS) && per_axis.iter().product::<u64>() <= DENSE_MAX_CELLS;
        fits.then(|| QueryCells::Dense { lo, cells_per_m, slots: Vec::new() })
    }

    /// Cell of a point, counted from the bounds' low corner (so every index of the box is
    /// non-negative and fits a key).
    fn cell(&self, p: &Point) -> [i64; 3] {
        match &self.cells {
            QueryCells::Dense { lo, cells_per_m, .. } => dense_cell(p, lo, *cells_per_m).map(|c| c as i64),
            QueryCells::Hashed { lo, cells_per_m, .. } => [0, 1, 2].map(|a| ((p[a] as f64 - lo[a]) * cells_per_m).floor() as i64),
        }
    }

    /// The key of a cell: its row-major index in the dense table (`None` outside the bounds,
    /// where no cloud point is looked up), or its packed coordinates.
    fn key(&self, c: &[i64; 3]) -> Option<u64> {
        match self.cells {
            QueryCells::Dense { .. } => {
                let within = (0..3).all(|a| (0..self.dims[a] as i64).contains(&c[a]));
                within.then(|| (c[2] as u64 * self.dims[1] + c[1] as u64) * self.dims[0] + c[0] as u64)
            }
            QueryCells::Hashed { .. } => packed_cell(c),
        }
    }

    /// [`visit_near_queries`] over `cloud`, whose first point has index `first` in the
    /// whole cloud (the index `visit` is given).
    pub fn visit<F: FnMut(u32, u32, f32)>(&self, cloud: &[Point], first: u32, mut visit: F) {
        let mut near = |ci: usize, c: &Point, range: u32| {
            let (s, e) = self.ranges[range as usize];
            for &(_, qi) in &self.keyed[s as usize..e as usize] {
                let q = self.queries[qi as usize];
                let (dx, dy, dz) = (c[0] - q[0], c[1] - q[1], c[2] - q[2]);
                let d2 = dx * dx + dy * dy + dz * dz;
                if d2 <= self.radius * self.radius {
                    visit(qi, first + ci as u32, d2);
                }
            }
        };
        match &self.cells {
            QueryCells::Dense { slots, .. } => {
                let mut block = [OUTSIDE_BOUNDS; NEAR_BLOCK];
                for (b, chunk) in cloud.chunks(NEAR_BLOCK).enumerate() {
                    let block = &mut block[..chunk.len()];
                    self.dense_keys(chunk, block);
                    for (k, (c, &key)) in chunk.iter().zip(block.iter()).enumerate() {
                        // `OUTSIDE_BOUNDS` is past the table (at most 2^20 slots).
                        match slots.get(key as usize) {
                            Some(&range) if range != NO_QUERIES => near(b * NEAR_BLOCK + k, c, range),
                            _ => {}
                        }
                    }
                }
            }
            QueryCells::Hashed { map, .. } => {
                for (ci, c) in cloud.iter().enumerate() {
                    if !c.iter().all(|v| v.is_finite()) {
                        continue;
                    }
                    let cell = self.cell(c);
                    if !(0..3).all(|a| (0..self.dims[a] as i64).contains(&cell[a])) {
                        continue;
                    }
                    if let Some(range) = packed_cell(&cell).and_then(|k| map.get(k)) {
                        near(ci, c, range);
                    }
                }
            }
        }
    }

    /// Each point's dense-table key, [`OUTSIDE_BOUNDS`] for one outside the bounds.
    fn dense_keys(&self, points: &[Point], keys: &mut [u32]) {
        let QueryCells::Dense { lo, cells_per_m, .. } = &self.cells else {
            return;
        };
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above), the only requirement of
            // `dense_keys_avx2`; the code is `dense_keys_portable`'s, compiled for wider
            // vectors (the same f32 operations as `dense_cell`, so the same cells).
            unsafe { self.dense_keys_avx2(points, keys, lo, *cells_per_m) };
            return;
        }
        self.dense_keys_portable(points, keys, lo, *cells_per_m);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn dense_keys_avx2(&self, points: &[Point], keys: &mut [u32], lo: &[f32; 3], cells_per_m: f32) {
        self.dense_keys_portable(points, keys, lo, cells_per_m)
    }

    /// [`dense_cell`] and [`Self::key`], branch-free so that it vectorises.
    #[inline(always)]
    fn dense_keys_portable(&self, points: &[Point], keys: &mut [u32], lo: &[f32; 3], cells_per_m: f32) {
        let [nx, ny, nz] = self.dims.map(|d| d as f32);
        let (row, slab) = (self.dims[0] as i32, (self.dims[0] * self.dims[1]) as i32);
        for (p, key) in points.iter().zip(keys.iter_mut()) {
            let [fx, fy, fz] = dense_cell(p, lo, cells_per_m);
            // NaN fails every comparison; an infinite coordinate is outside.
            let within = (fx >= 0.0) & (fy >= 0.0) & (fz >= 0.0) & (fx < nx) & (fy < ny) & (fz < nz);
            // SAFETY: each clamped into [0, dims - 1] (NaN to 0 by `max`), and dims <= 2048:
            // finite and within i32, all `to_int_unchecked` needs.
            let (cx, cy, cz) = unsafe {
                (
                    fx.max(0.0).min(nx - 1.0).to_int_unchecked::<i32>(),
                    fy.max(0.0).min(ny - 1.0).to_int_unchecked::<i32>(),
                    fz.max(0.0).min(nz - 1.0).to_int_unchecked::<i32>(),
                )
            };
            let index = cz * slab + cy * row + cx;
            *key = if within { index as u32 } else { OUTSIDE_BOUNDS };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn bad_input_is_an_error() {
        assert!(RadiusGrid::new(&[], 0.1).is_err());
        assert!(RadiusGrid::new(&[[0.0; 3]], 0.0).is_err());
        assert!(RadiusGrid::new(&[[0.0; 3], [1.0e3, 0.0, 0.0]], 1.0e-4).is_err());
        let g = RadiusGrid::new(&[[0.0; 3]], 0.1).unwrap();
        let mut n = 0;
        g.visit(&[f32::NAN, 0.0, 0.0], |_, _, _| n += 1);
        assert_eq!(n, 0);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn equals_brute_force(pts in proptest::collection::vec(prop::array::uniform3(-0.2f32..0.2), 1..300), q in prop::array::uniform3(-0.3f32..0.3), r in 0.01f32..0.2) {
            let g = RadiusGrid::new(&pts, r).unwrap();
            let mut got = Vec::new();
            g.visit(&q, |i, p, _| { got.push(i); assert_eq!(p, pts[i as usize]); });
            got.sort_unstable();
            let expect: Vec<u32> = pts.iter().enumerate().filter(|(_, p)| {
                let (dx, dy, dz) = (p[0] - q[0], p[1] - q[1], p[2] - q[2]);
                dx * dx + dy * dy + dz * dz <= r * r
            }).map(|(i, _)| i as u32).collect();
            prop_assert_eq!(got, expect);
        }
    }
    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]
        #[test]
        fn near_queries_equal_brute_force(
            queries in proptest::collection::vec(prop::array::uniform3(-0.2f32..0.2), 0..20),
            cloud in proptest::collection::vec(prop::array::uniform3(-0.3f32..0.3), 0..400),
            r in 0.01f32..0.2,
            offset in prop::array::uniform3(-50.0f32..50.0),
        ) {
            // Far from the origin, where f32 keeps fewer bits of a cell.
            let shift = |v: Vec<Point>| -> Vec<Point> { v.into_iter().map(|p| [0, 1, 2].map(|a| p[a] + offset[a])).collect() };
            let (queries, cloud) = (shift(queries), shift(cloud));
            // Points at the radius along each axis and each diagonal of every query: the
            // pairs that cell rounding would lose first.
            let mut cloud = cloud;
            let diagonal = r / 3f32.sqrt();
            for q in &queries {
                for a in 0..3 {
                    for sign in [-1.0, 1.0] {
                        let mut c = *q;
                        c[a] += sign * r;
                        cloud.push(c);
                    }
                }
                for k in 0..8 {
                    cloud.push([0, 1, 2].map(|a| q[a] + if k >> a & 1 == 0 { -diagonal } else { diagonal }));
                }
            }
            let mut got = Vec::new();
            visit_near_queries(&queries, &cloud, r, |q, c, d2| got.push((q, c, d2))).unwrap();
            got.sort_by_key(|a| (a.0, a.1));
            prop_assert_eq!(got, brute_force_pairs(&queries, &cloud, r));
        }
    }

    /// Brute force for [`near_queries_equal_brute_force`] and the hashed table's test.
    fn brute_force_pairs(queries: &[Point], cloud: &[Point], r: f32) -> Vec<(u32, u32, f32)> {
        let mut expect = Vec::new();
        for (qi, q) in queries.iter().enumerate() {
            for (ci, c) in cloud.iter().enumerate() {
                let (dx, dy, dz) = (c[0] - q[0], c[1] - q[1], c[2] - q[2]);
                let d2 = dx * dx + dy * dy + dz * dz;
                if d2 <= r * r {
                    expect.push((qi as u32, ci as u32, d2));
                }
            }
        }
        expect
    }

    #[test]
    fn near_queries_spread_past_the_dense_table_use_the_hashed_one() {
        use rand::{Rng, SeedableRng};
        // Two clusters 20 m apart on every axis at a 1 cm radius: 2000^3 cells.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut around = |c: f32, n: usize, spread: f32| -> Vec<Point> {
            (0..n).map(|_| [0, 1, 2].map(|_| c + rng.random_range(-spread..spread))).collect()
        };
        let queries: Vec<Point> = [around(0.0, 30, 0.03), around(20.0, 30, 0.03)].concat();
        let mut cloud: Vec<Point> = [around(0.0, 2000, 0.05), around(20.0, 2000, 0.05), around(10.0, 50, 10.0)].concat();
        cloud.extend([[f32::NAN, 0.0, 0.0], [0.0, f32::INFINITY, 0.0]]);
        let near = NearQueries::new(&queries, 0.01).unwrap();
        assert!(matches!(near.cells, QueryCells::Hashed { .. }));
        let mut got = Vec::new();
        near.visit(&cloud, 0, |q, c, d2| got.push((q, c, d2)));
        got.sort_by_key(|a| (a.0, a.1));
        let expect = brute_force_pairs(&queries, &cloud, 0.01);
        assert!(expect.len() > 100);
        assert_eq!(got, expect);
    }

    #[test]
    fn near_queries_skip_bad_cloud_points_and_refuse_bad_queries() {
        let mut n = 0;
        visit_near_queries(&[[0.0; 3]], &[[f32::NAN, 0.0, 0.0], [0.0, 0.0, 0.01]], 0.05, |_, c, _| {
            assert_eq!(c, 1);
            n += 1;
        })
        .unwrap();
        assert_eq!(n, 1);
        assert!(visit_near_queries(&[[f32::INFINITY, 0.0, 0.0]], &[], 0.05, |_, _, _| {}).is_err());
        assert!(visit_near_queries(&[[0.0; 3]], &[], 0.0, |_, _, _| {}).is_err());
        assert!(visit_near_queries(&[[0.0; 3], [1.0e3, 0.0, 0.0]], &[], 1.0e-4, |_, _, _| {}).is_err());
    }
}
