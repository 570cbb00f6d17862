//! A z-buffer of what the camera saw: per pixel, the depth of the nearest observed surface.
//! Space behind it along the camera ray is occupied or unknown, never known to be free; a
//! point "behind" the image is one farther along its ray than the surface seen there.
//!
//! Built from a depth camera's points with its intrinsics (each valid pixel back-projects to
//! one point and projects onto the same pixel again, so the buffer is the depth image), or,
//! for a bare cloud, from a pinhole grid fitted to the cloud's directions (x/z, y/z) with a
//! pitch from its density. The camera is the frame's origin, looking along +z.

use rayon::prelude::*;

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

/// Clouds of at least this many points are binned on all threads, each into its own buffer,
/// merged cell by cell; below it one thread is faster than the second buffer and the merge.
const PARALLEL_MIN_POINTS: usize = 1 << 16;
/// Cells per task of the merge.
const MERGE_CELLS_PER_TASK: usize = 1 << 15;

/// A point the grid cannot hold: a fitted grid's bounds missed it.
struct OutsideGrid;

/// The z-buffer of `points` over `cells` cells: `bin` gives a point's cell (`Ok(None)` to
/// leave it out). Keeping the nearer depth is independent of the order, so the buffer is the
/// same on any number of `threads`.
fn zbuffer(
    points: &[Point],
    cells: usize,
    threads: usize,
    bin: impl Fn(&Point) -> Result<Option<usize>, OutsideGrid> + Sync,
) -> Result<Vec<f32>, OutsideGrid> {
    let serial = |points: &[Point]| {
        let mut depth = vec![f32::INFINITY; cells];
        for p in points {
            if let Some(i) = bin(p)? {
                nearer(&mut depth[i], p[2]);
            }
        }
        Ok(depth)
    };
    if threads < 2 || points.len() < PARALLEL_MIN_POINTS {
        return serial(points);
    }
    let parts = points.par_chunks(points.len().div_ceil(threads)).map(serial).collect::<Result<Vec<_>, _>>()?;
    let mut parts = parts.into_iter();
    let mut depth = parts.next().unwrap_or_else(|| vec![f32::INFINITY; cells]);
    for other in parts {
        depth.par_chunks_mut(MERGE_CELLS_PER_TASK).zip(other.par_chunks(MERGE_CELLS_PER_TASK)).for_each(|(d, o)| {
            for (d, &o) in d.iter_mut().zip(o) {
                nearer(d, o);
            }
        });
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

/// Whether a fitted grid bins `p`: in front of the camera, with finite directions.
fn projectable(p: &Point) -> bool {
    p[2] > MIN_DEPTH_M && p[0].is_finite() && p[1].is_finite()
}

/// The bounds of x/z and y/z over the points in front of the camera (the camera at the
/// origin looking along +z); `None` without any.
pub fn tangent_bounds<'a>(points: impl Iterator<Item = &'a Point>) -> Option<([f32; 2], [f32; 2])> {
    let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
    for p in points.filter(|p| p[2] > MIN_DEPTH_M) {
        let inv_z = 1.0 / p[2];
        let t = [p[0] * inv_z, p[1] * inv_z];
        if !(t[0].is_finite() && t[1].is_finite()) {
            continue;
        }
        for a in 0..2 {
            lo[a] = lo[a].min(t[a]);
            hi[a] = hi[a].max(t[a]);
        }
    }
    (lo[0] <= hi[0]).then_some((lo, hi))
}

impl RangeImage {
    /// The z-buffer of `points` seen through `camera`: points outside the image or behind the
    /// camera are left out.
    pub fn from_points(points: &[Point], camera: CameraIntrinsics) -> RangeImage {
        Self::from_points_on(points, camera, rayon::current_num_threads())
    }

    fn from_points_on(points: &[Point], camera: CameraIntrinsics, threads: usize) -> RangeImage {
        let mut image = RangeImage { camera, depth: Vec::new(), fill_gaps: false };
        let cells = camera.width as usize * camera.height as usize;
        let depth = zbuffer(points, cells, threads, |p| Ok(image.pixel(p)));
        image.depth = depth.unwrap_or_else(|OutsideGrid| vec![f32::INFINITY; cells]);
        image
    }

    /// The z-buffer of a cloud without intrinsics, on a grid fitted to it; `None` when no
    /// point lies in front of the camera.
    pub fn fitted(points: &[Point], grid: &FittedGrid) -> Option<RangeImage> {
        // The grid's bounds from every `BOUNDS_STRIDE`-th point, widened by a margin: one
        // division per point in all, in the binning pass. A point outside those bounds (an
        // extreme direction the stride skipped) sends the fit round again on exact bounds.
        Self::fitted_on(points, grid, rayon::current_num_threads())
    }

    fn fitted_on(points: &[Point], grid: &FittedGrid, threads: usize) -> Option<RangeImage> {
        let count = if threads > 1 && points.len() >= PARALLEL_MIN_POINTS {
            points.par_iter().filter(|p| projectable(p)).count()
        } else {
            points.iter().filter(|p| projectable(p)).count()
        };
        if count == 0 {
            return None;
        }
        let (lo, hi) = tangent_bounds(points.iter().step_by(BOUNDS_STRIDE)).or_else(|| tangent_bounds(points.iter()))?;
        let margin = BOUNDS_MARGIN * (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-6);
        let widened = ([lo[0] - margin, lo[1] - margin], [hi[0] + margin, hi[1] + margin]);
        if let Some(image) = Self::binned(points, count, widened, grid, threads) {
            return Some(image);
        }
        let exact = tangent_bounds(points.iter())?;
        Self::binned(points, count, exact, grid, threads)
    }

    /// The z-buffer on a grid over the directions `lo..hi` with the pitch `grid` gives
    /// `count` points; `None` when a point falls outside.
    fn binned(points: &[Point], count: usize, (lo, hi): ([f32; 2], [f32; 2]), grid: &FittedGrid, threads: usize) -> Option<RangeImage> {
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
        let mut image = RangeImage { camera, depth: Vec::new(), fill_gaps: true };
        let cells = camera.width as usize * camera.height as usize;
        let bin = |p: &Point| if projectable(p) { image.pixel(p).map(Some).ok_or(OutsideGrid) } else { Ok(None) };
        image.depth = zbuffer(points, cells, threads, bin).ok()?;
        Some(image)
    }

    /// Row-major index of the pixel `p` projects onto (nearest pixel centre).
    #[inline]
    fn pixel(&self, p: &Point) -> Option<usize> {
        self.pixel_uv(p).map(|(u, v)| v * self.camera.width as usize + u)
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

    #[test]
    fn every_thread_count_builds_the_same_buffer() {
        use rand::{Rng, SeedableRng};
        // Above the parallel threshold: a noisy slanted surface, repeated pixels and points
        // outside the view, behind the camera and non-finite.
        let k = CameraIntrinsics { width: 320, height: 240, fx: 300.0, fy: 300.0, cx: 159.5, cy: 119.5 };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut points: Vec<Point> = (0..3 * PARALLEL_MIN_POINTS)
            .map(|_| {
                let (u, v) = (rng.random_range(-20.0..340.0f32), rng.random_range(-20.0..260.0f32));
                let p = k.unproject(u, v, 0.5 + 0.001 * u + rng.random_range(0.0..0.05f32));
                [p.x, p.y, p.z]
            })
            .collect();
        points.extend([[0.0, 0.0, -0.3], [f32::NAN, 0.0, 0.5], [0.0, f32::INFINITY, 0.5]]);
        let serial = RangeImage::from_points_on(&points, k, 1);
        assert!(serial.observed_pixels() > 60_000);
        for threads in [2, 3, 8] {
            assert_eq!(RangeImage::from_points_on(&points, k, threads), serial, "{threads} threads");
            assert_eq!(
                RangeImage::fitted_on(&points, &FittedGrid::default(), threads),
                RangeImage::fitted_on(&points, &FittedGrid::default(), 1)
            );
        }
    }
}
