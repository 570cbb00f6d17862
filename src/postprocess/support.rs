//! The support surfaces of a frame (table, bin floor and walls), for every planner and
//! without a model: the request's known supports when it gives them, else planes found in
//! the frame. Support points never form an instance, never carry a cup and are never the
//! only thing between the jaws; no gripper part may go below a support.

use multigrasp_geometry::Point;
use multigrasp_geometry::gripper::Disc;
use multigrasp_geometry::neighbors::NearQueries;
use multigrasp_geometry::plane::{FoundPlane, Plane, PlaneFitConfig, depth_noise_per_m2, support_planes};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Cloud points per task of the seed-patch count.
const SEED_PATCH_CHUNK: usize = 32_768;

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupportConfig {
    pub enabled: bool,
    /// How planes are searched in a frame without known supports.
    pub fit: PlaneFitConfig,
    /// A point less than this above a support belongs to it, metres, or less than
    /// `noise_sigmas` × the depth noise measured on the support at the point's depth where
    /// that is more. Items thinner than this merge with the table: 6 mm keeps a 1 cm flat
    /// pack an object at working distance (tested); from 1.5 m, where a depth camera's noise
    /// reaches 5 mm, a 1 cm pack cannot be told from the table and is not grasped.
    pub point_tolerance_m: f32,
    /// How many standard deviations of the measured depth noise a support point may lie
    /// above its support.
    pub noise_sigmas: f32,
    /// A gripper part may reach this far below a support (plane fit and depth noise), m.
    pub gripper_tolerance_m: f32,
    /// What a grasp seeded on no object instance needs around its seed.
    pub seed_patch: SeedPatchConfig,
}

/// A grasp seeded on a point of no object instance (a far object keeps too few of the
/// sampled points to form one) is kept only where the frame's full cloud shows a surface
/// standing off the supports around the seed: a far object does, a few noisy depth pixels
/// above a bare table do not (3 σ of a depth camera's noise is 12 mm at 1.3 m, and one
/// table pixel in a thousand lies above that). The analytic planner seeds only on instances.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SeedPatchConfig {
    /// Radius of the patch around the seed, metres.
    pub radius_m: f32,
    /// Fewest cloud points off the supports in the patch (the seed counts).
    pub min_points: u32,
    /// Smallest share of the patch's cloud points that are off the supports.
    pub min_fraction: f32,
}

impl Default for SeedPatchConfig {
    fn default() -> Self {
        SeedPatchConfig { radius_m: 0.01, min_points: 4, min_fraction: 0.2 }
    }
}

/// Largest seed patch: wider than this it would take in the objects beside the seed, m.
const MAX_SEED_PATCH_RADIUS_M: f32 = 0.1;

impl Default for SupportConfig {
    fn default() -> Self {
        SupportConfig {
            enabled: true,
            fit: PlaneFitConfig::default(),
            point_tolerance_m: 0.006,
            noise_sigmas: 3.0,
            gripper_tolerance_m: 0.002,
            seed_patch: SeedPatchConfig::default(),
        }
    }
}

impl SupportConfig {
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        super::positive("support.point_tolerance_m", self.point_tolerance_m)?;
        super::positive("support.noise_sigmas", self.noise_sigmas)?;
        super::positive("support.gripper_tolerance_m", self.gripper_tolerance_m)?;
        let patch = &self.seed_patch;
        super::positive("support.seed_patch.radius_m", patch.radius_m)?;
        if patch.radius_m > MAX_SEED_PATCH_RADIUS_M {
            return Err(("support.seed_patch.radius_m", format!("must be <= {MAX_SEED_PATCH_RADIUS_M} m, got {}", patch.radius_m)));
        }
        if patch.min_points == 0 {
            return Err(("support.seed_patch.min_points", "must be >= 1 (the seed itself)".into()));
        }
        if !(patch.min_fraction.is_finite() && (0.0..=1.0).contains(&patch.min_fraction)) {
            return Err(("support.seed_patch.min_fraction", format!("must be within [0, 1], got {}", patch.min_fraction)));
        }
        self.fit.validate().map_err(|(field, reason)| (support_fit_field(field), reason))
    }
}

/// `support.fit.<field>` for the fit's own field names.
fn support_fit_field(field: &'static str) -> &'static str {
    match field {
        "inlier_distance_m" => "support.fit.inlier_distance_m",
        "iterations" => "support.fit.iterations",
        "max_scored_points" => "support.fit.max_scored_points",
        "min_inlier_fraction" => "support.fit.min_inlier_fraction",
        "secondary_inlier_fraction" => "support.fit.secondary_inlier_fraction",
        "bounding_fraction" => "support.fit.bounding_fraction",
        "noise_sigmas" => "support.fit.noise_sigmas",
        _ => "support.fit",
    }
}

/// Where a frame's supports came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SupportSource {
    /// The check is off, or the frame has no plane large enough to be a support.
    None,
    /// Found in the frame.
    Estimated,
    /// The request's known supports (base frame, moved into the camera frame).
    Given,
}

impl SupportSource {
    pub fn name(self) -> &'static str {
        match self {
            SupportSource::None => "none",
            SupportSource::Estimated => "estimated",
            SupportSource::Given => "given",
        }
    }
}

/// The supports of one frame, camera frame, each facing the camera.
#[derive(Clone, Debug, PartialEq)]
pub struct Supports {
    pub source: SupportSource,
    /// With the number of the planner's points within `point_tolerance_m` of each.
    pub planes: Vec<FoundPlane>,
    point_tolerance_m: f32,
    gripper_tolerance_m: f32,
    noise_sigmas: f32,
    seed_patch: SeedPatchConfig,
    /// The supports' measured depth noise σ(z) = `noise_per_m2` · z², 1/m.
    pub noise_per_m2: f32,
}

/// Points within this many point tolerances of a support are its noise samples.
const NOISE_BAND: f32 = 3.0;

impl Default for Supports {
    fn default() -> Self {
        Supports::none()
    }
}

impl Supports {
    /// No supports: nothing is masked or rejected.
    pub fn none() -> Self {
        Supports {
            source: SupportSource::None,
            planes: Vec::new(),
            point_tolerance_m: 0.0,
            gripper_tolerance_m: 0.0,
            noise_sigmas: 0.0,
            seed_patch: SeedPatchConfig::default(),
            noise_per_m2: 0.0,
        }
    }

    /// The known supports when there are any, else the planes found in `points` (the
    /// planner's sampled points).
    pub fn of_frame(points: &[Point], known: &[Plane], config: &SupportConfig) -> Self {
        if !config.enabled {
            return Supports::none();
        }
        let (source, planes) = if known.is_empty() {
            let found = support_planes(points, &config.fit);
            (if found.is_empty() { SupportSource::None } else { SupportSource::Estimated }, found)
        } else {
            (SupportSource::Given, known.iter().map(|&plane| FoundPlane { plane, inliers: 0 }).collect())
        };
        let mut supports = Supports {
            source,
            planes,
            point_tolerance_m: config.point_tolerance_m,
            gripper_tolerance_m: config.gripper_tolerance_m,
            noise_sigmas: config.noise_sigmas,
            seed_patch: config.seed_patch,
            noise_per_m2: 0.0,
        };
        supports.noise_per_m2 = supports.measure_noise(points);
        // Report how many of the planner's points each support holds, the same way for
        // found and given planes.
        for k in 0..supports.planes.len() {
            let plane = supports.planes[k].plane;
            supports.planes[k].inliers = points.iter().filter(|p| plane.distance(p) < supports.tolerance_at(p)).count();
        }
        supports
    }

    /// The depth noise of the supports as `σ(z) = c·z²`, measured on the points near a
    /// support ([`depth_noise_per_m2`]).
    fn measure_noise(&self, points: &[Point]) -> f32 {
        depth_noise_per_m2(points.iter().map(|p| (self.height(p), p[2])), NOISE_BAND * self.point_tolerance_m)
    }

    /// The support-point tolerance at `p`'s depth.
    fn tolerance_at(&self, p: &Point) -> f32 {
        self.point_tolerance_m.max(self.noise_sigmas * self.noise_per_m2 * p[2] * p[2])
    }

    pub fn is_empty(&self) -> bool {
        self.planes.is_empty()
    }

    /// Height of `p` above the nearest support (negative below one); +∞ without supports.
    pub fn height(&self, p: &Point) -> f32 {
        self.planes.iter().map(|s| s.plane.distance(p)).fold(f32::INFINITY, f32::min)
    }

    /// Whether `p` belongs to a support (or lies below one, outside a bin's wall).
    pub fn holds_point(&self, p: &Point) -> bool {
        self.height(p) < self.tolerance_at(p)
    }

    /// Whether a gripper point at `p` would be inside a support.
    pub fn blocks_gripper(&self, p: &Point) -> bool {
        self.height(p) < -self.gripper_tolerance_m
    }

    /// Whether any part of `disc` (its rim reaches lowest) would be inside a support.
    pub fn blocks_disc(&self, disc: &Disc) -> bool {
        self.planes.iter().any(|s| {
            let n = &s.plane.normal;
            let drop = disc.radius * (1.0 - disc.axis.dot(n).powi(2)).max(0.0).sqrt();
            s.plane.distance(&[disc.centre.x, disc.centre.y, disc.centre.z]) - drop < -self.gripper_tolerance_m
        })
    }

    /// For each seed, whether `cloud` (the frame's full cloud, denser than the sampled points)
    /// shows a surface off the supports around it ([`SeedPatchConfig`]). Without supports
    /// every seed passes: there is nothing to tell an object from.
    pub fn seeds_on_surfaces(&self, cloud: &[Point], seeds: &[Point]) -> Vec<bool> {
        if self.is_empty() {
            return vec![true; seeds.len()];
        }
        let patch = &self.seed_patch;
        if seeds.is_empty() {
            return Vec::new();
        }
        let Ok(near) = NearQueries::new(seeds, patch.radius_m) else {
            // Seeds are the planner's finite points and the radius is range-checked: only
            // seeds spread over more than 650 m could get here, and none is kept then.
            return vec![false; seeds.len()];
        };
        // (points within the radius, of them off every support) per seed, chunks of the
        // cloud on all threads.
        let count = |(i, chunk): (usize, &[Point])| {
            let mut counts = vec![(0u32, 0u32); seeds.len()];
            near.visit(chunk, (i * SEED_PATCH_CHUNK) as u32, |q, c, _| {
                let (all, off) = &mut counts[q as usize];
                *all += 1;
                if !self.holds_point(&cloud[c as usize]) {
                    *off += 1;
                }
            });
            counts
        };
        let counts = cloud.par_chunks(SEED_PATCH_CHUNK).enumerate().map(count).reduce(
            || vec![(0, 0); seeds.len()],
            |mut a, b| {
                a.iter_mut().zip(b).for_each(|(a, b)| *a = (a.0 + b.0, a.1 + b.1));
                a
            },
        );
        counts.iter().map(|&(all, off)| off >= patch.min_points && off as f32 >= patch.min_fraction * all as f32).collect()
    }

    /// Index of the support each point belongs to (the nearest one it is within the
    /// tolerance of), for the maps.
    pub fn labels(&self, points: &[Point]) -> Vec<Option<u8>> {
        points
            .iter()
            .map(|p| {
                let (k, h) = self.planes.iter().enumerate().map(|(k, s)| (k, s.plane.distance(p))).min_by(|a, b| a.1.total_cmp(&b.1))?;
                (h < self.tolerance_at(p)).then_some(k as u8)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use multigrasp_geometry::nalgebra::Vector3;

    /// A table at z = 0.6 and a 1 cm flat pack lying on it (camera looking down +z).
    fn table_with_a_flat_pack() -> Vec<Point> {
        let mut pts = Vec::new();
        for i in 0..100 {
            for j in 0..100 {
                pts.push([-0.2 + i as f32 * 0.004, -0.2 + j as f32 * 0.004, 0.6]);
            }
        }
        for i in 0..30 {
            for j in 0..20 {
                pts.push([i as f32 * 0.003, j as f32 * 0.003, 0.59]);
            }
        }
        pts
    }

    #[test]
    fn a_seed_needs_a_surface_off_the_table_around_it() {
        let mut cloud = table_with_a_flat_pack();
        // Two noisy pixels 8 mm above bare table (beyond the 6 mm tolerance), 5 cm apart;
        // and a far object, sparse (points 5 mm apart): a 2 cm square 3 cm above the table.
        let (noise_a, noise_b) = ([0.1, -0.1, 0.592], [0.1, -0.05, 0.592]);
        cloud.extend([noise_a, noise_b]);
        for i in 0..5 {
            for j in 0..5 {
                cloud.push([-0.15 + i as f32 * 0.005, 0.1 + j as f32 * 0.005, 0.57]);
            }
        }
        let s = Supports::of_frame(&cloud, &[], &SupportConfig::default());
        assert!(!s.is_empty());
        let object = [-0.14, 0.11, 0.57];
        let pack = [0.04, 0.03, 0.59];
        assert_eq!(s.seeds_on_surfaces(&cloud, &[noise_a, object, noise_b, pack]), [false, true, false, true]);
        // Nothing to tell objects from without supports.
        assert_eq!(Supports::none().seeds_on_surfaces(&cloud, &[noise_a]), [true]);
    }

    #[test]
    fn a_flat_pack_stays_an_object_on_a_found_table() {
        let pts = table_with_a_flat_pack();
        let s = Supports::of_frame(&pts, &[], &SupportConfig::default());
        assert_eq!(s.source, SupportSource::Estimated);
        assert_eq!(s.planes.len(), 1);
        assert_eq!(s.planes[0].inliers, 100 * 100);
        assert!(s.holds_point(&[0.1, 0.1, 0.6]) && s.holds_point(&[0.1, 0.1, 0.5945]));
        // The pack's top, 10 mm above the table, is no support point: 6 mm is the tolerance.
        assert!(!s.holds_point(&[0.01, 0.01, 0.59]));
        assert!(!s.holds_point(&[0.01, 0.01, 0.5935]));
        // Below the table: a finger there is blocked beyond 2 mm.
        assert!(!s.blocks_gripper(&[0.0, 0.0, 0.6015]));
        assert!(s.blocks_gripper(&[0.0, 0.0, 0.603]));
        let labels = s.labels(&pts);
        assert_eq!(labels.iter().filter(|l| l.is_some()).count(), 100 * 100);
    }

    #[test]
    fn the_tolerance_grows_with_the_noise_measured_at_each_depth() {
        // A tilted table from 0.5 to 1.5 m deep with depth noise 0.5 mm + 2 mm/m² · z²
        // (a RealSense D435's), on a fixed pseudo-random sequence.
        let mut state = 12345u64;
        let mut gauss = || {
            let mut u = || {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((state >> 40) as f32 + 0.5) / (1u64 << 24) as f32
            };
            let (a, b) = (u(), u());
            (-2.0 * a.ln()).sqrt() * (std::f32::consts::TAU * b).cos()
        };
        let mut pts = Vec::new();
        for i in 0..200 {
            for j in 0..100 {
                let (x, y) = (-0.5 + i as f32 * 0.005, -0.25 + j as f32 * 0.005);
                let z = 1.0 + x;
                let sigma = 0.0005 + 0.002 * z * z;
                pts.push([x, y, z + sigma * gauss()]);
            }
        }
        let s = Supports::of_frame(&pts, &[], &SupportConfig::default());
        assert_eq!(s.planes.len(), 1);
        let near = s.tolerance_at(&[0.0, 0.0, 0.55]);
        let far = s.tolerance_at(&[0.0, 0.0, 1.45]);
        assert_eq!(near, 0.006, "near: {near}");
        // 3 σ at 1.45 m is 14 mm; the measure sees it within 25 %.
        assert!((far - 0.0141).abs() < 0.0035, "far: {far}");
        // Nearly every table point is a support point at every depth.
        let held = pts.iter().filter(|p| s.holds_point(p)).count();
        assert!(held as f32 > 0.99 * pts.len() as f32, "{held} of {}", pts.len());
    }

    #[test]
    fn known_supports_replace_the_fit_and_off_means_none() {
        let pts = table_with_a_flat_pack();
        // A known table 5 cm higher than the cloud's: everything is below it.
        let known = Plane::new(Vector3::new(0.0, 0.0, -1.0), 0.55).unwrap();
        let s = Supports::of_frame(&pts, &[known], &SupportConfig::default());
        assert_eq!(s.source, SupportSource::Given);
        assert_eq!(s.planes[0].inliers, pts.len());
        let off = Supports::of_frame(&pts, &[known], &SupportConfig { enabled: false, ..Default::default() });
        assert_eq!(off.source, SupportSource::None);
        assert!(!off.holds_point(&[0.0, 0.0, 0.6]) && !off.blocks_gripper(&[0.0, 0.0, 2.0]));
        assert_eq!(off.height(&[0.0, 0.0, 0.6]), f32::INFINITY);
    }
}
