//! A z-buffer of what the camera saw: per pixel, the depth of the nearest observed surface.
//! Space behind it along the camera ray is occupied or unknown, never known to be free; a
//! point "behind" the image is one farther along its ray than the surface seen there.
//!
//! Built from a depth camera's points with its intrinsics (each valid pixel back-projects to
//! one point and projects onto the same pixel again, so the buffer is the depth image), or,
//! for a bare cloud, from a pinhole grid fitted to the cloud's directions (x/z, y/z) with a
//! pitch from its density. The camera is the frame's origin, looking along +z.

use crate::Point;
use crate::camera::CameraIntrinsics;

/// Depth of the nearest observed surface per pixel; `f32::INFINITY` where nothing was seen.
#[derive(Clone, Debug, PartialEq)]
pub struct RangeImage {
    pub camera: CameraIntrinsics,
    depth: Vec<f32>,
    /// A fitted grid's pitch is finer than the cloud's spacing, so some cells inside a seen
    /// surface hold no point: such a gap reads as the farthest surface seen in the cells
    /// around it (the background between two surfaces rather than the nearer one, so
    /// silhouettes do not grow). A depth image's unobserved pixel is a real dropout.
    fill_gaps: bool,
}

/// How a grid is fitted to a cloud without intrinsics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FittedGrid {
    /// Pitch = this × the mean spacing of the cloud's directions: below 1 keeps silhouettes
    /// sharp (a cell holds its nearest point) and leaves empty cells, which constrain nothing.
    pub pitch_factor: f32,
    /// Bounds on the pitch, in tangent units (radians near the axis).
    pub min_pitch: f32,
    pub max_pitch: f32,
    /// Largest number of cells; the pitch grows to stay below it.
    pub max_cells: usize,
}

impl Default for FittedGrid {
    fn default() -> Self {
        FittedGrid { pitch_factor: 0.75, min_pitch: 2e-4, max_pitch: 0.02, max_cells: 4 << 20 }
    }
}

/// Points closer to the camera plane than this are not projected (they would blow up x/z).
const MIN_DEPTH_M: f32 = 1e-3;
/// A fitted grid's bounds come from every this-many-th point, widened by this share of the
/// larger span on each side.
const BOUNDS_STRIDE: usize = 16;
const BOUNDS_MARGIN: f32 = 0.02;

/// A point the grid cannot hold: a fitted grid's bounds missed it.
struct OutsideGrid;

/// Points projected per block: the projection of a block is one branch-free
/// loop the compiler vectorises, the depth comparisons a second, scalar one.
const BIN_BLOCK: usize = 64;
/// A block's cell for a point left out (behind the camera, non-finite, or outside a depth
/// camera's image).
const SKIP: u32 = u32::MAX;
/// A block's cell for a point outside a fitted grid.
const OUTSIDE: u32 = u32::MAX - 1;
/// The largest f32 below 2^31 (i32's range).
const I32_MAX_F32: f32 = 2_147_483_520.0;

/// How points find their cell: the camera's projection, and what a point that projects
/// outside the image means.
#[derive(Clone, Copy)]
struct Binning {
    camera: CameraIntrinsics,
    /// A fitted grid covers every projectable point: one outside it is an error (the bounds
    /// were sampled and missed it), where a depth camera's image just leaves it out.
    outside_is_error: bool,
}

impl Binning {
    /// Each point's row-major cell into `index` (as long as `points`), [`SKIP`] for one left
    /// out; an error for a point outside a fitted grid.
    fn project(&self, points: &[Point], index: &mut [u32]) -> Result<(), OutsideGrid> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked just above), the only requirement of
            // `project_avx2`; the code is `project_portable`'s, compiled for wider vectors
            // (no FMA: a point's pixel rounds as in `RangeImage::pixel_uv`).
            unsafe { self.project_avx2(points, index) };
        } else {
            self.project_portable(points, index);
        }
        #[cfg(not(target_arch = "x86_64"))]
        self.project_portable(points, index);
        if self.outside_is_error && index.contains(&OUTSIDE) { Err(OutsideGrid) } else { Ok(()) }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn project_avx2(&self, points: &[Point], index: &mut [u32]) {
        self.project_portable(points, index)
    }

    /// The same rounding as [`RangeImage::pixel_uv`], branch-free, so that it vectorises.
    #[inline(always)]
    fn project_portable(&self, points: &[Point], index: &mut [u32]) {
        let c = &self.camera;
        let (w, h) = (c.width as f32, c.height as f32);
        let outside = if self.outside_is_error { OUTSIDE } else { SKIP };
        // The last column and row as floats, and below 2^31.
        let last = |n: u32| (n.saturating_sub(1) as f32).min(I32_MAX_F32);
        let (last_col, last_row) = (last(c.width), last(c.height));
        for (p, cell) in points.iter().zip(index.iter_mut()) {
            let inv_z = 1.0 / p[2];
            let u = c.fx * p[0] * inv_z + c.cx + 0.5;
            let v = c.fy * p[1] * inv_z + c.cy + 0.5;
            let inside = u >= 0.0 && v >= 0.0 && u < w && v < h;
            // The column and row clamped into the image before the conversion (`inside`
            // says whether they were there): a width beyond f32's integers could round
            // `u < w` up to the edge, and a clamped finite value converts without the
            // saturating cast's per-lane fix-ups. Below 2^32 pixels (the API allows far
            // fewer) the index cannot wrap.
            // SAFETY: `max` turns NaN into 0 and `min` bounds the value by `last_*`, which is
            // below 2^31: finite and within i32, all `to_int_unchecked` needs.
            let col = unsafe { u.max(0.0).min(last_col).to_int_unchecked::<i32>() } as u32;
            let row = unsafe { v.max(0.0).min(last_row).to_int_unchecked::<i32>() } as u32;
            *cell = if !projectable(p) {
                SKIP
            } else if inside {
                row.wrapping_mul(c.width).wrapping_add(col)
            } else {
                outside
            };
        }
    }
}

/// The z-buffer of `points` over the camera's pixels, on one thread: a second one gained
/// nothing at 300 000 points (BENCHMARKS.md, z-buffers), the pass being bound by memory.
fn zbuffer(points: &[Point], binning: Binning) -> Result<Vec<f32>, OutsideGrid> {
    let cells = binning.camera.width as usize * binning.camera.height as usize;
    let mut depth = vec![f32::INFINITY; cells];
    let mut block = [SKIP; BIN_BLOCK];
    for chunk in points.chunks(BIN_BLOCK) {
        let block = &mut block[..chunk.len()];
        binning.project(chunk, block)?;
        for (p, &cell) in chunk.iter().zip(block.iter()) {
            // `SKIP` lies past any image the API allows (2^32 - 1 pixels and more).
            if let Some(d) = depth.get_mut(cell as usize) {
                nearer(d, p[2]);
            }
        }
    }
    Ok(depth)
}

/// Keeps the nearer depth in `cell`; `z` is finite and positive here, so a plain comparison
/// does what `f32::min` does without its NaN handling, in the loop over every point.
#[inline(always)]
fn nearer(cell: &mut f32, z: f32) {
    if z < *cell {
        *cell = z;
    }
}

/// Whether a fitted grid bins `p`: in front of the camera, with finite directions. `&`, not
/// `&&`: branch-free, in the binning loop the compiler vectorises.
#[inline(always)]
fn projectable(p: &Point) -> bool {
    (p[2] > MIN_DEPTH_M) & p[0].is_finite() & p[1].is_finite()
}

/// The bounds of x/z and y/z over the points in front of the camera (the camera at the
/// origin looking along +z); `None` without any.
pub fn tangent_bounds<'a>(points: impl Iterator<Item = &'a Point>) -> Option<([f32; 2], [f32; 2])> {
    counted_tangent_bounds(points).map(|(lo, hi, _)| (lo, hi))
}

/// [`tangent_bounds`] and the number of points they cover.
fn counted_tangent_bounds<'a>(points: impl Iterator<Item = &'a Point>) -> Option<([f32; 2], [f32; 2], usize)> {
    let (mut lo, mut hi, mut count) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2], 0);
    for p in points.filter(|p| p[2] > MIN_DEPTH_M) {
        let inv_z = 1.0 / p[2];
        let t = [p[0] * inv_z, p[1] * inv_z];
        if !(t[0].is_finite() && t[1].is_finite()) {
            continue;
        }
        count += 1;
        for a in 0..2 {
            lo[a] = lo[a].min(t[a]);
            hi[a] = hi[a].max(t[a]);
        }
    }
    (count > 0).then_some((lo, hi, count))
}

impl RangeImage {
    /// The z-buffer of `points` seen through `camera`: points outside the image or behind the
    /// camera are left out.
    pub fn from_points(points: &[Point], camera: CameraIntrinsics) -> RangeImage {
        let cells = camera.width as usize * camera.height as usize;
        let depth = zbuffer(points, Binning { camera, outside_is_error: false });
        // Never an error: a depth camera's image leaves out what falls outside it.
        let depth = depth.unwrap_or_else(|OutsideGrid| vec![f32::INFINITY; cells]);
        RangeImage { camera, depth, fill_gaps: false }
    }

    /// The z-buffer of a cloud without intrinsics, on a grid fitted to it; `None` when no
    /// point lies in front of the camera.
    pub fn fitted(points: &[Point], grid: &FittedGrid) -> Option<RangeImage> {
        // The grid's bounds from every `BOUNDS_STRIDE`-th point, widened by a margin: one
        // division per point in all, in the binning pass. A point outside those bounds (an
        // extreme direction the stride skipped) sends the fit round again on exact bounds.
        // The number of points binned, which sets the pitch, is estimated from the same
        // sample (a pass over the whole cloud costs a third of the binning); a sample
        // without any point in front of the camera falls back on the whole cloud, exactly.
        let sampled = points.len().div_ceil(BOUNDS_STRIDE);
        let (lo, hi, count) = match counted_tangent_bounds(points.iter().step_by(BOUNDS_STRIDE)) {
            Some((lo, hi, seen)) => (lo, hi, (seen * points.len()).div_ceil(sampled)),
            None => counted_tangent_bounds(points.iter())?,
        };
        let margin = BOUNDS_MARGIN * (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-6);
        let widened = ([lo[0] - margin, lo[1] - margin], [hi[0] + margin, hi[1] + margin]);
        if let Some(image) = Self::binned(points, count, widened, grid) {
            return Some(image);
        }
        let exact = tangent_bounds(points.iter())?;
        Self::binned(points, count, exact, grid)
    }

    /// The z-buffer on a grid over the directions `lo..hi` with the pitch `grid` gives
    /// `count` points; `None` when a point falls outside.
    fn binned(points: &[Point], count: usize, (lo, hi): ([f32; 2], [f32; 2]), grid: &FittedGrid) -> Option<RangeImage> {
        let (span_u, span_v) = ((hi[0] - lo[0]).max(1e-6), (hi[1] - lo[1]).max(1e-6));
        let spacing = (span_u * span_v / count as f32).sqrt();
        let mut pitch = (grid.pitch_factor * spacing).clamp(grid.min_pitch, grid.max_pitch);
        let cells = |pitch: f32| ((span_u / pitch).ceil() as usize + 1) * ((span_v / pitch).ceil() as usize + 1);
        while cells(pitch) > grid.max_cells {
            pitch *= 1.25;
        }
        let camera = CameraIntrinsics {
            width: (span_u / pitch).ceil() as u32 + 1,
            height: (span_v / pitch).ceil() as u32 + 1,
            fx: 1.0 / pitch,
            fy: 1.0 / pitch,
            // Pixel centres at integer coordinates: the lowest direction falls on pixel 0.
            cx: -lo[0] / pitch,
            cy: -lo[1] / pitch,
        };
        let depth = zbuffer(points, Binning { camera, outside_is_error: true }).ok()?;
        Some(RangeImage { camera, depth, fill_gaps: true })
    }

    /// The column and row of the pixel `p` projects onto. Rounds by truncating `+ 0.5` (the
    /// coordinate is known to be >= 0 there): `f32::round` is a libm call on baseline x86-64,
    /// and this runs per point of every frame.
    #[inline]
    fn pixel_uv(&self, p: &Point) -> Option<(usize, usize)> {
        if !(p[2] > MIN_DEPTH_M) {
            return None;
        }
        let c = &self.camera;
        let inv_z = 1.0 / p[2];
        let u = c.fx * p[0] * inv_z + c.cx + 0.5;
        let v = c.fy * p[1] * inv_z + c.cy + 0.5;
        if !(u >= 0.0 && v >= 0.0 && u < c.width as f32 && v < c.height as f32) {
            return None;
        }
        // Through i32: one instruction on x86-64, where f32 -> u64 is a branchy sequence.
        Some((u as i32 as usize, v as i32 as usize))
    }

    /// How far `p` lies behind the surface seen along its ray, metres (negative in front of
    /// it); `None` where the camera saw nothing on that ray or `p` is outside the view.
    /// Inline: the free-space check asks it per gripper sample, from another crate.
    #[inline]
    pub fn depth_behind(&self, p: &Point) -> Option<f32> {
        let (u, v) = self.pixel_uv(p)?;
        let d = match self.depth[v * self.camera.width as usize + u] {
            d if d.is_finite() || !self.fill_gaps => d,
            _ => self.gap_depth(u, v),
        };
        d.is_finite().then(|| p[2] - d)
    }

    /// The farthest observed depth among the 8 pixels around `(u, v)`; +∞ when none is
    /// observed.
    fn gap_depth(&self, u: usize, v: usize) -> f32 {
        let w = self.camera.width as usize;
        let h = self.camera.height as usize;
        let mut far = f32::NEG_INFINITY;
        for y in v.saturating_sub(1)..(v + 2).min(h) {
            for d in &self.depth[y * w + u.saturating_sub(1)..y * w + (u + 2).min(w)] {
                if d.is_finite() {
                    far = far.max(*d);
                }
            }
        }
        if far.is_finite() { far } else { f32::INFINITY }
    }

    /// Pixels with an observation.
    pub fn observed_pixels(&self) -> usize {
        self.depth.iter().filter(|d| d.is_finite()).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::depth::{DepthConfig, depth_to_cloud};

    fn camera() -> CameraIntrinsics {
        CameraIntrinsics { width: 64, height: 48, fx: 60.0, fy: 60.0, cx: 31.5, cy: 23.5 }
    }

    #[test]
    fn a_depth_image_comes_back_pixel_for_pixel() {
        let k = camera();
        // A slanted surface with a hole and a raised block.
        let raw: Vec<u16> = (0..k.width * k.height)
            .map(|i| {
                let (u, v) = (i % k.width, i / k.width);
                if u == 5 && v == 7 {
                    0
                } else if (20..30).contains(&u) && (10..20).contains(&v) {
                    500
                } else {
                    600 + (u + 2 * v) as u16
                }
            })
            .collect();
        let cloud = depth_to_cloud(&raw, &k.into(), &DepthConfig::default()).unwrap();
        let (points, _) = cloud.valid_points();
        let image = RangeImage::from_points(&points, k);
        assert_eq!(image.observed_pixels(), points.len());
        for (i, r) in raw.iter().enumerate() {
            let expected = if *r == 0 { f32::INFINITY } else { *r as f32 / 1000.0 };
            assert!((image.depth[i] - expected).abs() < 1e-6 || expected.is_infinite() && image.depth[i].is_infinite(), "pixel {i}");
        }
        // 2 cm behind the block's centre pixel; in front of it; an unobserved ray.
        let behind = k.unproject(25.0, 15.0, 0.52);
        assert!((image.depth_behind(&[behind.x, behind.y, behind.z]).unwrap() - 0.02).abs() < 1e-5);
        let front = k.unproject(25.0, 15.0, 0.45);
        assert!(image.depth_behind(&[front.x, front.y, front.z]).unwrap() < 0.0);
        let hole = k.unproject(5.0, 7.0, 0.9);
        assert_eq!(image.depth_behind(&[hole.x, hole.y, hole.z]), None);
        // Outside the view and behind the camera: no observation.
        assert_eq!(image.depth_behind(&[10.0, 0.0, 0.5]), None);
        assert_eq!(image.depth_behind(&[0.0, 0.0, -0.5]), None);
    }

    #[test]
    fn the_nearest_surface_wins_a_pixel() {
        let k = camera();
        let p = k.unproject(10.0, 10.0, 0.8);
        let q = k.unproject(10.0, 10.0, 0.6);
        let image = RangeImage::from_points(&[[p.x, p.y, p.z], [q.x, q.y, q.z]], k);
        assert!((image.depth_behind(&[p.x, p.y, p.z]).unwrap() - 0.2).abs() < 1e-5);
    }

    #[test]
    fn a_direction_the_bounds_stride_skipped_is_still_in_the_grid() {
        // A dense patch, and one far-off point that is not on the stride: the fit goes round
        // again on exact bounds and the point is seen.
        let mut points: Vec<Point> = (0..4000).map(|i| [(i % 64) as f32 * 1e-3, (i / 64) as f32 * 1e-3, 0.5]).collect();
        points[5] = [0.4, 0.3, 0.5];
        let image = RangeImage::fitted(&points, &FittedGrid::default()).unwrap();
        assert!(image.depth_behind(&[0.4, 0.3, 0.5]).is_some_and(|d| d.abs() < 1e-6));
        assert!(image.depth_behind(&[0.0, 0.0, 0.6]).is_some_and(|d| (d - 0.1).abs() < 1e-5));
    }

    #[test]
    fn a_fitted_grid_agrees_with_the_camera_it_came_from() {
        // A dense table at 0.7 m with a block at 0.6 m, seen by a 160 × 120 camera.
        let k = CameraIntrinsics { width: 160, height: 120, fx: 150.0, fy: 150.0, cx: 79.5, cy: 59.5 };
        let mut points = Vec::new();
        for v in 0..k.height {
            for u in 0..k.width {
                let z = if (60..100).contains(&u) && (40..80).contains(&v) { 0.6 } else { 0.7 };
                let p = k.unproject(u as f32, v as f32, z);
                points.push([p.x, p.y, p.z]);
            }
        }
        let exact = RangeImage::from_points(&points, k);
        let fitted = RangeImage::fitted(&points, &FittedGrid::default()).unwrap();
        // Away from the block's silhouette both say the same about every probe.
        let mut compared = 0;
        for v in (2..k.height - 2).step_by(3) {
            for u in (2..k.width - 2).step_by(3) {
                let near_edge =
                    [58, 59, 60, 61, 62, 98, 99, 100, 101, 102].contains(&u) || [38, 39, 40, 41, 42, 78, 79, 80, 81, 82].contains(&v);
                if near_edge {
                    continue;
                }
                for z in [0.55f32, 0.65, 0.75] {
                    let p = k.unproject(u as f32, v as f32, z);
                    let q = [p.x, p.y, p.z];
                    let (a, b) = (exact.depth_behind(&q).unwrap(), fitted.depth_behind(&q).unwrap());
                    assert_eq!(a > 0.0, b > 0.0, "pixel ({u}, {v}) at {z}: {a} vs {b}");
                    compared += 1;
                }
            }
        }
        assert!(compared > 3000);
        // A gap cell inside a surface reads as the surface around it, on the table and on
        // the block; beside the block it reads as the table behind.
        let gaps = fitted.depth.iter().filter(|d| d.is_infinite()).count();
        assert!(gaps > 0, "a grid finer than the cloud has gaps");
        for (i, d) in fitted.depth.iter().enumerate() {
            if d.is_finite() {
                continue;
            }
            let w = fitted.camera.width as usize;
            let around = fitted.gap_depth(i % w, i / w);
            assert!(around == f32::INFINITY || (around - 0.6).abs() < 1e-3 || (around - 0.7).abs() < 1e-3, "{around}");
        }
        assert!(RangeImage::fitted(&[[0.0, 0.0, -1.0]], &FittedGrid::default()).is_none());
    }

    /// The buffer of the vectorised binning, against a plain loop over `pixel_uv` (the rule
    /// every query uses), on both kinds of grid.
    fn reference_buffer(image: &RangeImage, points: &[Point]) -> Vec<f32> {
        let mut depth = vec![f32::INFINITY; image.depth.len()];
        for p in points {
            if let Some((u, v)) = image.pixel_uv(p) {
                let d = &mut depth[v * image.camera.width as usize + u];
                *d = d.min(p[2]);
            }
        }
        depth
    }

    proptest::proptest! {
        #[test]
        fn binning_puts_each_point_on_its_query_pixel(
            raw in proptest::collection::vec((-1.2f32..1.2, -1.0f32..1.0, -0.2f32..2.0), 1..400),
            width in 1u32..50, height in 1u32..40, f in 5.0f32..80.0,
        ) {
            let mut points: Vec<Point> = raw.iter().map(|&(x, y, z)| [x, y, z]).collect();
            // Points on pixel borders (u + 0.5 an integer) and off the image's edges.
            let k = CameraIntrinsics { width, height, fx: f, fy: f, cx: (width as f32 - 1.0) / 2.0, cy: (height as f32 - 1.0) / 2.0 };
            for u in [-1.0f32, -0.5, 0.0, width as f32 - 0.5, width as f32] {
                let p = k.unproject(u, 0.5, 0.7);
                points.push([p.x, p.y, p.z]);
            }
            points.extend([[f32::NAN, 0.0, 0.5], [0.0, f32::INFINITY, 0.5], [0.0, 0.0, f32::NAN]]);
            let exact = RangeImage::from_points(&points, k);
            proptest::prop_assert_eq!(&exact.depth, &reference_buffer(&exact, &points));
            if let Some(fitted) = RangeImage::fitted(&points, &FittedGrid::default()) {
                proptest::prop_assert_eq!(&fitted.depth, &reference_buffer(&fitted, &points));
                // A fitted grid covers every projectable point: each reads its own surface
                // or a nearer one.
                for p in points.iter().filter(|p| projectable(p)) {
                    proptest::prop_assert!(fitted.depth_behind(p).is_some_and(|d| d >= 0.0));
                }
            }
        }
    }
}
