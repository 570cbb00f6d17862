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
    lo: [f64; 3],
    hi: [f64; 3],
    /// Cells per metre, a hair under `1 / radius`: cells a hair over the radius, so two points
    /// within the radius are never two cells apart, whatever the rounding.
    cells_per_m: f64,
    /// `(cell key, query)`, sorted: each cell's queries are one slice.
    keyed: Vec<(u64, u32)>,
    cells: CoordHashMap,
    ranges: Vec<(u32, u32)>,
}

impl<'a> NearQueries<'a> {
    /// The grid over `queries` (finite) for `radius` (positive, and not so small that the
    /// queries span over 65 000 cells on an axis).
    pub fn new(queries: &'a [Point], radius: f32) -> Result<Self> {
        let (lo, hi) = grid_bounds(queries, "queries", radius, radius as f64)?;
        let mut grid = Self {
            queries,
            radius,
            lo,
            hi,
            cells_per_m: (1.0 - 1e-6) / radius as f64,
            keyed: Vec::with_capacity(queries.len() * 27),
            cells: CoordHashMap::with_capacity(queries.len() * 27),
            ranges: Vec::new(),
        };
        for (i, q) in queries.iter().enumerate() {
            let c = grid.cell(q);
            for dz in -1..=1 {
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        if let Some(k) = packed_cell(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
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
                grid.cells.insert_if_absent(key, grid.ranges.len() as u32);
                grid.ranges.push((n as u32, n as u32));
            }
            if let Some(last) = grid.ranges.last_mut() {
                last.1 = n as u32 + 1;
            }
        }
        Ok(grid)
    }

    /// Cell of a point, counted from `lo` (so every index of the box is non-negative and fits
    /// a key).
    fn cell(&self, p: &Point) -> [i64; 3] {
        [0, 1, 2].map(|a| ((p[a] as f64 - self.lo[a]) * self.cells_per_m).floor() as i64)
    }

    /// [`visit_near_queries`] over `cloud`, whose first point has index `first` in the
    /// whole cloud (the index `visit` is given).
    pub fn visit<F: FnMut(u32, u32, f32)>(&self, cloud: &[Point], first: u32, mut visit: F) {
        let (lo, hi) = (self.lo, self.hi);
        let r2 = self.radius * self.radius;
        for (ci, c) in cloud.iter().enumerate() {
            if !(0..3).all(|a| (c[a] as f64) >= lo[a] && (c[a] as f64) <= hi[a]) {
                continue;
            }
            let Some((s, e)) = packed_cell(&self.cell(c)).and_then(|k| self.cells.get(k)).map(|r| self.ranges[r as usize]) else {
                continue;
            };
            for &(_, qi) in &self.keyed[s as usize..e as usize] {
                let q = self.queries[qi as usize];
                let (dx, dy, dz) = (c[0] - q[0], c[1] - q[1], c[2] - q[2]);
                let d2 = dx * dx + dy * dy + dz * dz;
                if d2 <= r2 {
                    visit(qi, first + ci as u32, d2);
                }
            }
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
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn near_queries_equal_brute_force(
            queries in proptest::collection::vec(prop::array::uniform3(-0.2f32..0.2), 0..20),
            cloud in proptest::collection::vec(prop::array::uniform3(-0.3f32..0.3), 0..400),
            r in 0.01f32..0.2,
        ) {
            let mut got = Vec::new();
            visit_near_queries(&queries, &cloud, r, |q, c, d2| got.push((q, c, d2))).unwrap();
            got.sort_by_key(|a| (a.0, a.1));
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
            prop_assert_eq!(got, expect);
        }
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
