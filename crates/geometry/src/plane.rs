//! Planes and the support surfaces of a frame (table, bin floor, bin walls), found by
//! sequential RANSAC with a least-squares refit.
//!
//! Camera convention: the camera sits at the origin, so every plane is oriented with its
//! normal towards the camera (the free side) and a positive distance of the origin.

use nalgebra::{Isometry3, Matrix3, SymmetricEigen, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::Point;

/// Most RANSAC hypotheses per plane a configuration may ask for (the default is 200).
pub const MAX_FIT_ITERATIONS: usize = 10_000;

/// The plane `normal · p + offset = 0`; `normal` has unit length.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    pub normal: Vector3<f32>,
    pub offset: f32,
}

impl Plane {
    /// Signed distance, positive on the side `normal` points to.
    pub fn distance(&self, p: &Point) -> f32 {
        self.normal.x * p[0] + self.normal.y * p[1] + self.normal.z * p[2] + self.offset
    }

    /// `None` for a non-finite or zero normal or a non-finite offset; the normal is
    /// normalised (and the offset scaled with it).
    pub fn new(normal: Vector3<f32>, offset: f32) -> Option<Plane> {
        let norm = normal.norm();
        if !(norm.is_finite() && norm > 1e-9 && offset.is_finite()) {
            return None;
        }
        Some(Plane { normal: normal / norm, offset: offset / norm })
    }

    /// The plane through three points, facing the camera at the origin; `None` when they
    /// are (nearly) collinear.
    pub fn through(a: &Point, b: &Point, c: &Point) -> Option<Plane> {
        let u = Vector3::new(b[0] - a[0], b[1] - a[1], b[2] - a[2]);
        let v = Vector3::new(c[0] - a[0], c[1] - a[1], c[2] - a[2]);
        let n = u.cross(&v);
        let norm = n.norm();
        if !(norm > 1e-9) {
            return None;
        }
        Some(Plane::facing_origin(n / norm, &Vector3::new(a[0], a[1], a[2])))
    }

    /// A plane through `on` with unit normal `n`, flipped so the origin is on its positive side.
    pub fn facing_origin(n: Vector3<f32>, on: &Vector3<f32>) -> Plane {
        let offset = -n.dot(on);
        if offset < 0.0 { Plane { normal: -n, offset: -offset } } else { Plane { normal: n, offset } }
    }

    /// The same plane expressed in another frame: `to_frame` maps this plane's frame into it.
    pub fn transformed(&self, to_frame: &Isometry3<f32>) -> Plane {
        // n·p + d = 0 with p = R⁻¹(q − t)  ⇒  (R n)·q + (d − (R n)·t) = 0.
        let n = to_frame.rotation * self.normal;
        Plane { normal: n, offset: self.offset - n.dot(&to_frame.translation.vector) }
    }
}

/// How planes are searched and when a frame has a support.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlaneFitConfig {
    /// A point within this distance of a plane is one of its inliers, metres.
    pub inlier_distance_m: f32,
    /// RANSAC hypotheses per plane.
    pub iterations: usize,
    /// Hypotheses are scored on at most this many points (a seeded random subset); the refit
    /// uses every point.
    pub max_scored_points: usize,
    /// The largest plane must hold at least this share of the points, or the frame has no
    /// support at all (a close-up of one object, a cloud already cut to the objects).
    pub min_inlier_fraction: f32,
    /// Further planes (bin walls, a second shelf) must hold at least this share.
    pub secondary_inlier_fraction: f32,
    /// Largest number of planes searched.
    pub max_planes: usize,
    /// Share of every other plane's inliers that must lie on a support's free side: a
    /// support has nothing large below it, so a carton's top (the table lies below it) or
    /// side (the table extends on both sides) is no support.
    pub bounding_fraction: f32,
    /// A plane's inliers lie within the larger of `inlier_distance_m` and this many standard
    /// deviations of the depth noise measured on the plane at the point's depth: a depth
    /// camera's axial noise grows with z² (5 mm σ at 1.5 m), and a fixed band would leave a
    /// far table's noise tails as planes of their own, below the table.
    pub noise_sigmas: f32,
    pub seed: u64,
}

impl Default for PlaneFitConfig {
    fn default() -> Self {
        PlaneFitConfig {
            inlier_distance_m: 0.006,
            iterations: 200,
            max_scored_points: 2048,
            min_inlier_fraction: 0.15,
            secondary_inlier_fraction: 0.05,
            max_planes: 4,
            bounding_fraction: 0.95,
            noise_sigmas: 3.0,
            seed: 0,
        }
    }
}

impl PlaneFitConfig {
    /// `Err((field, reason))` names the first field out of range.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let fraction = |field: &'static str, v: f32| {
            if v.is_finite() && (0.0..=1.0).contains(&v) { Ok(()) } else { Err((field, format!("must be within [0, 1], got {v}"))) }
        };
        if !(self.inlier_distance_m.is_finite() && self.inlier_distance_m > 0.0) {
            return Err(("inlier_distance_m", format!("must be finite and positive, got {}", self.inlier_distance_m)));
        }
        if self.iterations == 0 || self.iterations > MAX_FIT_ITERATIONS {
            // 2^32 hypotheses loaded from a configuration file stalled every frame.
            return Err(("iterations", format!("must be within [1, {MAX_FIT_ITERATIONS}], got {}", self.iterations)));
        }
        if self.max_scored_points < 3 {
            return Err(("max_scored_points", format!("must be at least 3, got {}", self.max_scored_points)));
        }
        fraction("min_inlier_fraction", self.min_inlier_fraction)?;
        fraction("secondary_inlier_fraction", self.secondary_inlier_fraction)?;
        fraction("bounding_fraction", self.bounding_fraction)?;
        if !(self.noise_sigmas.is_finite() && self.noise_sigmas > 0.0) {
            return Err(("noise_sigmas", format!("must be finite and positive, got {}", self.noise_sigmas)));
        }
        Ok(())
    }
}

/// A plane and how many of the searched points lie within the inlier distance of it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FoundPlane {
    pub plane: Plane,
    pub inliers: usize,
}

/// The largest plane of `points` (RANSAC then least squares), or `None` when none holds
/// `min_inlier_fraction` of them.
pub fn dominant_plane(points: &[Point], config: &PlaneFitConfig) -> Option<FoundPlane> {
    let scored = scored_subset(points, config);
    let (plane, count) = ransac(&scored, config, &mut ChaCha8Rng::seed_from_u64(config.seed))?;
    if (count as f32) < config.min_inlier_fraction * scored.len() as f32 {
        return None;
    }
    let tol = config.inlier_distance_m;
    Some(refit(points, plane, |_| tol))
}

/// The support surfaces of a frame: every large plane that has (almost) nothing large on
/// its far side, largest first; empty when the largest plane holds less than
/// `min_inlier_fraction` of the points.
pub fn support_planes(points: &[Point], config: &PlaneFitConfig) -> Vec<FoundPlane> {
    let mut remaining = scored_subset(points, config);
    let total = remaining.len();
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let tol = config.inlier_distance_m;
    // Each plane with its inliers among the searched points.
    let mut found: Vec<(FoundPlane, Vec<Point>)> = Vec::new();
    // `noise_sigmas` × the depth noise's `c` (σ = c·z²).
    let mut noise: Option<f32> = None;
    while found.len() < config.max_planes {
        let Some((plane, count)) = ransac(&remaining, config, &mut rng) else { break };
        let share = if found.is_empty() { config.min_inlier_fraction } else { config.secondary_inlier_fraction };
        if (count as f32) < share * total as f32 || count < 3 {
            break;
        }
        let first = refit(points, plane, |_| tol);
        // The noise is the camera's: measured on the largest plane (the table, mostly), it
        // holds for the others (on a carton's face it would take the table beside it in).
        let noise = *noise.get_or_insert_with(|| {
            config.noise_sigmas * depth_noise_per_m2(points.iter().map(|p| (first.plane.distance(p), p[2])), NOISE_BAND * tol)
        });
        let band = |p: &Point| noise_band(tol, noise, p);
        let fitted = refit(points, first.plane, band);
        let (inliers, rest): (Vec<Point>, Vec<Point>) = remaining.iter().partition(|p| fitted.plane.distance(p).abs() < band(p));
        if inliers.is_empty() {
            break;
        }
        remaining = rest;
        found.push((fitted, inliers));
    }
    let noise = noise.unwrap_or(0.0);
    (0..found.len())
        .filter(|&i| {
            let support = &found[i].0.plane;
            found.iter().enumerate().filter(|(j, _)| *j != i).all(|(_, (_, others))| {
                let free = others.iter().filter(|p| support.distance(p) > -noise_band(tol, noise, p)).count();
                free as f32 >= config.bounding_fraction * others.len() as f32
            })
        })
        .map(|i| found[i].0)
        .collect()
}

/// Points within this many inlier distances of a plane are its noise samples.
const NOISE_BAND: f32 = 3.0;
/// Fewest noise samples for the noise to be measured.
const NOISE_MIN_SAMPLES: usize = 30;
/// Median absolute deviation to standard deviation, for Gaussian noise.
const MAD_TO_SIGMA: f32 = 1.4826;

/// The depth noise of points on a surface as `σ(z) = c·z²` (a stereo depth camera's axial
/// error grows with the square of the distance): `c` from the median of `|h| / z²` over the
/// `(h, z)` pairs (height above the surface, depth) with `|h| < band`, so that objects
/// standing on it (a minority of those points) do not move it; 0 with fewer than 30 pairs.
pub fn depth_noise_per_m2(heights: impl Iterator<Item = (f32, f32)>, band: f32) -> f32 {
    let mut ratios: Vec<f32> = heights.filter(|&(h, z)| z > 0.0 && h.abs() < band).map(|(h, z)| h.abs() / (z * z)).collect();
    if ratios.len() < NOISE_MIN_SAMPLES {
        return 0.0;
    }
    let mid = ratios.len() / 2;
    let (_, median, _) = ratios.select_nth_unstable_by(mid, f32::total_cmp);
    MAD_TO_SIGMA * *median
}

/// `max(tol, k·z²)` at `p`: the half-width of a plane's inlier band with `k` sigmas of noise.
fn noise_band(tol: f32, k: f32, p: &Point) -> f32 {
    tol.max(k * p[2] * p[2])
}

/// At most `max_scored_points` of `points`, a seeded random subset.
fn scored_subset(points: &[Point], config: &PlaneFitConfig) -> Vec<Point> {
    if points.len() <= config.max_scored_points {
        return points.to_vec();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0x5eed_5eed);
    rand::seq::index::sample(&mut rng, points.len(), config.max_scored_points).into_iter().map(|i| points[i]).collect()
}

/// The best of `config.iterations` three-point hypotheses and its inlier count.
fn ransac(points: &[Point], config: &PlaneFitConfig, rng: &mut ChaCha8Rng) -> Option<(Plane, usize)> {
    let n = points.len();
    if n < 3 {
        return None;
    }
    let mut best: Option<(Plane, usize)> = None;
    for _ in 0..config.iterations {
        let (i, j, k) = (rng.random_range(0..n), rng.random_range(0..n), rng.random_range(0..n));
        let Some(plane) = Plane::through(&points[i], &points[j], &points[k]) else { continue };
        let inliers = points.iter().filter(|p| plane.distance(p).abs() < config.inlier_distance_m).count();
        if best.is_none_or(|(_, b)| inliers > b) {
            best = Some((plane, inliers));
        }
    }
    best
}

/// Least-squares plane of `plane`'s inliers among `points` (smallest eigenvector of their
/// covariance), with its inlier count; `plane` itself when fewer than three are inliers.
/// A point is an inlier within `tol(p)` of the plane.
fn refit(points: &[Point], plane: Plane, tol: impl Fn(&Point) -> f32) -> FoundPlane {
    let inliers: Vec<Vector3<f64>> =
        points.iter().filter(|p| plane.distance(p).abs() < tol(p)).map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)).collect();
    let count = |pl: &Plane| points.iter().filter(|p| pl.distance(p).abs() < tol(p)).count();
    if inliers.len() < 3 {
        return FoundPlane { plane, inliers: inliers.len() };
    }
    let mean = inliers.iter().sum::<Vector3<f64>>() / inliers.len() as f64;
    let mut cov = Matrix3::<f64>::zeros();
    for p in &inliers {
        let d = p - mean;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov);
    let Some((imin, _)) = eig.eigenvalues.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)) else {
        return FoundPlane { plane, inliers: inliers.len() };
    };
    let n = eig.eigenvectors.column(imin).into_owned().cast::<f32>();
    let refined = Plane::facing_origin(n.normalize(), &mean.cast::<f32>());
    if !(refined.normal.iter().all(|v| v.is_finite()) && refined.offset.is_finite()) {
        return FoundPlane { plane, inliers: inliers.len() };
    }
    FoundPlane { plane: refined, inliers: count(&refined) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn fit_iterations_are_bounded_by_name() {
        let with = |iterations| PlaneFitConfig { iterations, ..PlaneFitConfig::default() }.validate();
        assert!(with(1).is_ok() && with(MAX_FIT_ITERATIONS).is_ok());
        for bad in [0, MAX_FIT_ITERATIONS + 1, 1 << 32] {
            assert!(matches!(with(bad), Err(("iterations", _))), "{bad} iterations");
        }
    }

    /// A grid of points on `z = z0 + sx·x + sy·y` over `[x0, x1] × [y0, y1]`.
    fn sheet(x: (f32, f32), y: (f32, f32), step: f32, z: impl Fn(f32, f32) -> f32) -> Vec<Point> {
        let mut pts = Vec::new();
        let mut xi = x.0;
        while xi <= x.1 {
            let mut yi = y.0;
            while yi <= y.1 {
                pts.push([xi, yi, z(xi, yi)]);
                yi += step;
            }
            xi += step;
        }
        pts
    }

    /// A box's visible faces: top at `top`, standing on the table at `table`.
    fn box_top(cx: f32, cy: f32, half: f32, top: f32) -> Vec<Point> {
        sheet((cx - half, cx + half), (cy - half, cy + half), 0.002, |_, _| top)
    }

    #[test]
    fn finds_a_tilted_table_under_clutter() {
        let mut pts = sheet((-0.15, 0.15), (-0.15, 0.15), 0.005, |x, _| 0.7 + 0.1 * x);
        pts.extend(box_top(0.04, 0.04, 0.04, 0.62));
        let found = dominant_plane(&pts, &PlaneFitConfig::default()).unwrap();
        let expected = Vector3::new(0.1, 0.0, -1.0).normalize();
        assert!(found.plane.normal.dot(&expected) > 0.999, "{:?}", found.plane.normal);
        assert!(found.plane.distance(&[0.0, 0.0, 0.0]) > 0.0);
        assert!((found.plane.distance(&[0.0, 0.0, 0.62]) - 0.08 * expected.z.abs()).abs() < 2e-3);
        assert_eq!(found.inliers, 61 * 61);
        let supports = support_planes(&pts, &PlaneFitConfig::default());
        assert_eq!(supports.len(), 1, "{supports:?}");
        assert!(supports[0].plane.normal.dot(&expected) > 0.999);
    }

    /// A table filling a depth camera's frame from 1.25 m at 25° tilt (depths 1.25–1.8 m),
    /// seen along a 128 × 72 grid of rays over 70° × 42°, with the axial noise of a stereo
    /// camera, σ(z) = 0.5 mm + 2 mm/m² · z² (3.6–7 mm).
    fn far_noisy_table(seed: u64) -> (Vec<Point>, Vector3<f32>) {
        use rand_distr::{Distribution, Normal};
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let tilt = 25f32.to_radians();
        let n = Vector3::new(0.0, -tilt.sin(), -tilt.cos());
        let mut pts = Vec::new();
        for i in 0..128 {
            for j in 0..72 {
                let (ax, ay) = ((-35.0 + i as f32 * 70.0 / 127.0).to_radians(), (-21.0 + j as f32 * 42.0 / 71.0).to_radians());
                let d = Vector3::new(ax.tan(), ay.tan(), 1.0);
                let s = -1.25 / n.dot(&d);
                let z = s * d.z;
                let sigma = 0.0005 + 0.002 * z * z;
                let zn = z + Normal::new(0.0, sigma).unwrap().sample(&mut rng);
                pts.push([d.x * zn, d.y * zn, zn]);
            }
        }
        (pts, n)
    }

    #[test]
    fn a_far_noisy_table_filling_the_frame_is_one_support() {
        for seed in 0..4 {
            let (pts, n) = far_noisy_table(seed);
            let supports = support_planes(&pts, &PlaneFitConfig::default());
            assert_eq!(supports.len(), 1, "seed {seed}: {supports:?}");
            assert!(supports[0].plane.normal.dot(&n) > 0.999, "seed {seed}: {:?}", supports[0].plane.normal);
            // Nearly every table point within 3 σ of its depth's noise.
            assert!(supports[0].inliers as f32 > 0.97 * pts.len() as f32, "seed {seed}: {} of {}", supports[0].inliers, pts.len());
        }
    }

    #[test]
    fn depth_noise_is_measured_from_the_heights() {
        // |h| / z² of a Gaussian σ = c·z²: median |h| = 0.6745 σ.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let normal = rand_distr::Normal::new(0.0f32, 1.0).unwrap();
        let c = 0.002;
        let pairs: Vec<(f32, f32)> = (0..20_000)
            .map(|i| {
                let z = 0.5 + (i % 100) as f32 * 0.01;
                (rand_distr::Distribution::sample(&normal, &mut rng) * c * z * z, z)
            })
            .collect();
        let measured = depth_noise_per_m2(pairs.iter().copied(), 1.0);
        assert!((measured - c).abs() < 0.03 * c, "{measured}");
        assert_eq!(depth_noise_per_m2(pairs.iter().take(29).copied(), 1.0), 0.0);
    }

    #[test]
    fn a_sphere_has_no_support() {
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                let (t, p) = (i as f32 / 40.0 * std::f32::consts::PI, j as f32 / 40.0 * std::f32::consts::TAU);
                pts.push([0.05 * t.sin() * p.cos(), 0.05 * t.sin() * p.sin(), 0.6 + 0.05 * t.cos()]);
            }
        }
        let config = PlaneFitConfig { inlier_distance_m: 0.002, ..Default::default() };
        assert!(dominant_plane(&pts, &config).is_none());
        assert!(support_planes(&pts, &config).is_empty());
    }

    #[test]
    fn a_large_carton_top_is_not_a_support_but_the_table_below_it_is() {
        // The carton's top (z = 0.5) holds more points than the visible table (z = 0.7).
        let mut pts = box_top(0.0, 0.0, 0.09, 0.5);
        pts.extend(sheet((-0.3, 0.3), (-0.3, 0.3), 0.01, |_, _| 0.7));
        let top = pts.iter().filter(|p| p[2] == 0.5).count();
        assert!(top > pts.len() / 2, "the carton top must be the largest plane: {top} of {}", pts.len());
        let supports = support_planes(&pts, &PlaneFitConfig::default());
        assert_eq!(supports.len(), 1, "{supports:?}");
        assert!((supports[0].plane.distance(&[0.0, 0.0, 0.7])).abs() < 1e-3);
    }

    #[test]
    fn a_bin_floor_and_its_walls_are_supports() {
        // Camera above a 40 × 40 cm bin: floor at z = 0.8, walls x = ±0.2 from z 0.6 to 0.8.
        let mut pts = sheet((-0.2, 0.2), (-0.2, 0.2), 0.005, |_, _| 0.8);
        for sign in [-1.0f32, 1.0] {
            let mut z = 0.6;
            while z < 0.8 {
                let mut y = -0.2;
                while y <= 0.2 {
                    pts.push([sign * 0.2, y, z]);
                    y += 0.005;
                }
                z += 0.004;
            }
        }
        pts.extend(box_top(0.0, 0.0, 0.03, 0.74));
        let supports = support_planes(&pts, &PlaneFitConfig::default());
        assert_eq!(supports.len(), 3, "{supports:?}");
        // Every support faces the inside of the bin: its centre is on the free side.
        for s in &supports {
            assert!(s.plane.distance(&[0.0, 0.0, 0.7]) > 0.05, "{s:?}");
        }
    }

    #[test]
    fn transformed_planes_keep_their_points() {
        let plane = Plane::new(Vector3::new(0.0, 0.0, 2.0), -1.0).unwrap();
        assert!((plane.offset + 0.5).abs() < 1e-6);
        let t = Isometry3::from_parts(Translation3::new(0.1, -0.2, 0.3), UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1));
        let moved = plane.transformed(&t);
        for p in [[0.0, 0.0, 0.5f32], [1.0, -2.0, 0.5], [0.3, 0.1, 0.9]] {
            let q = t * nalgebra::Point3::from(p);
            assert!((plane.distance(&p) - moved.distance(&[q.x, q.y, q.z])).abs() < 1e-5);
        }
        assert!(Plane::new(Vector3::zeros(), 1.0).is_none());
        assert!(Plane::new(Vector3::z(), f32::NAN).is_none());
    }
}
