//! Model-free safety between any planner and the arm (SPEC §7): a grasp is rejected when a
//! part of its gripper (fingers, palm, cup, stem) or its approach path lies below a support
//! or behind a surface the camera saw (space the camera cannot see is not free), when a
//! cup would rest on a support, or when nothing but a support is between the jaws.

use std::time::{Duration, Instant};

use multigrasp_geometry::Point;
use multigrasp_geometry::grasp::{ParallelGrasp, VacuumGrasp};
use multigrasp_geometry::gripper::{BodyBox, GripperGeometry};
use multigrasp_geometry::nalgebra::{Rotation3, Vector3};
use multigrasp_geometry::neighbors::KdTree;
use multigrasp_geometry::range_image::{FittedGrid, RangeImage};
use serde::{Deserialize, Serialize};

use super::support::Supports;
use crate::frame::Frame;

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FreeSpaceConfig {
    pub enabled: bool,
    /// A gripper point may lie this far behind the surface seen along its ray (depth noise,
    /// a finger touching the far side of a thin edge), metres.
    pub tolerance_m: f32,
    /// The arm comes in along the approach from this far back; that path must be free too, m.
    pub approach_standoff_m: f32,
    /// Largest spacing of the points sampled on the gripper's parts, m.
    pub sample_spacing_m: f32,
    /// The cup's samples start this far above the contact (its lip touches the surface), m.
    pub lip_clearance_m: f32,
    /// For a cloud without intrinsics: the fitted grid's pitch in units of the cloud's mean
    /// angular spacing. Below 1 keeps silhouettes sharp in a sparse cloud (a cell takes its
    /// nearest point, so a coarse cell at an object's edge hides the space beside it; an
    /// empty cell constrains nothing, and a gripper part spans many cells).
    pub fitted_grid_pitch_factor: f32,
}

impl Default for FreeSpaceConfig {
    fn default() -> Self {
        FreeSpaceConfig {
            enabled: true,
            tolerance_m: 0.01,
            approach_standoff_m: 0.05,
            sample_spacing_m: 0.005,
            lip_clearance_m: 0.003,
            fitted_grid_pitch_factor: 0.75,
        }
    }
}

impl FreeSpaceConfig {
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        super::positive("free_space.tolerance_m", self.tolerance_m)?;
        super::positive("free_space.sample_spacing_m", self.sample_spacing_m)?;
        super::positive("free_space.lip_clearance_m", self.lip_clearance_m)?;
        super::positive("free_space.fitted_grid_pitch_factor", self.fitted_grid_pitch_factor)?;
        if !(self.approach_standoff_m.is_finite() && self.approach_standoff_m >= 0.0) {
            return Err(("free_space.approach_standoff_m", format!("must be finite and >= 0, got {}", self.approach_standoff_m)));
        }
        Ok(())
    }
}

/// Why a grasp was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rejection {
    /// A gripper part or the approach path lies below a support.
    BelowSupport,
    /// A gripper part or the approach path lies behind an observed surface.
    BehindSurface,
    /// The cup's contact is a support point.
    OnSupport,
    /// Nothing but support between the jaws.
    EmptyJaws,
}

/// Grasps rejected per reason, for the summary.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Rejections {
    pub below_support: u32,
    pub behind_surface: u32,
    pub on_support: u32,
    pub empty_jaws: u32,
}

impl Rejections {
    fn count(&mut self, r: Rejection) {
        match r {
            Rejection::BelowSupport => self.below_support += 1,
            Rejection::BehindSurface => self.behind_surface += 1,
            Rejection::OnSupport => self.on_support += 1,
            Rejection::EmptyJaws => self.empty_jaws += 1,
        }
    }

    pub fn total(&self) -> u32 {
        self.below_support + self.behind_surface + self.on_support + self.empty_jaws
    }
}

/// What one frame's grasps are checked against, built once per frame.
pub struct SafetyCheck<'a> {
    config: FreeSpaceConfig,
    gripper: GripperGeometry,
    supports: &'a Supports,
    /// `None` when the free-space check is off or the frame has no point in front of the camera.
    image: Option<RangeImage>,
    /// The planner's points that belong to no support, for the between-the-jaws test.
    objects: Option<(KdTree, Vec<Point>)>,
    /// Time spent building and asking, for the stage timings.
    pub elapsed: Duration,
    pub parallel: Rejections,
    pub vacuum: Rejections,
}

impl<'a> SafetyCheck<'a> {
    /// `points`: the planner's (cropped, sampled) points the supports were found in.
    pub fn new(frame: &Frame, points: &[Point], supports: &'a Supports, config: FreeSpaceConfig, gripper: GripperGeometry) -> Self {
        let start = Instant::now();
        let image = config.enabled.then(|| match frame.camera {
            Some(camera) => Some(RangeImage::from_points(&frame.points, camera)),
            None => {
                RangeImage::fitted(&frame.points, &FittedGrid { pitch_factor: config.fitted_grid_pitch_factor, ..FittedGrid::default() })
            }
        });
        let objects = (!supports.is_empty()).then(|| {
            let pts: Vec<Point> = points.iter().filter(|p| !supports.holds_point(p)).copied().collect();
            KdTree::new(&pts).ok().map(|t| (t, pts))
        });
        SafetyCheck {
            config,
            gripper,
            supports,
            image: image.flatten(),
            objects: objects.flatten(),
            elapsed: start.elapsed(),
            parallel: Rejections::default(),
            vacuum: Rejections::default(),
        }
    }

    /// Whether the check can reject anything at all.
    fn active(&self) -> bool {
        self.image.is_some() || !self.supports.is_empty()
    }

    /// `true` when `g` may go to the arm; a rejection is counted.
    pub fn accept_parallel(&mut self, g: &ParallelGrasp) -> bool {
        if !self.active() {
            return true;
        }
        let start = Instant::now();
        let verdict = self.judge_parallel(g);
        self.elapsed += start.elapsed();
        verdict.map(|r| self.parallel.count(r)).is_none()
    }

    /// `true` when `g` may go to the arm; a rejection is counted.
    pub fn accept_vacuum(&mut self, g: &VacuumGrasp) -> bool {
        if !self.active() {
            return true;
        }
        let start = Instant::now();
        let verdict = self.judge_vacuum(g);
        self.elapsed += start.elapsed();
        verdict.map(|r| self.vacuum.count(r)).is_none()
    }

    pub fn judge_parallel(&self, g: &ParallelGrasp) -> Option<Rejection> {
        let r = g.rotation();
        let region = self.gripper.jaw.closing_region(g.width, g.depth);
        if !self.supports.is_empty() && !self.objects_within(&region, g, &r) {
            return Some(Rejection::EmptyJaws);
        }
        self.judge_parallel_parts(g, &r)
    }

    /// The fingers, the palm and the approach corridor against supports and unseen space.
    /// A box reaches below a plane at a corner, and lies behind a surface at a point of a face
    /// its camera rays leave through: corners for the supports, exit faces for the z-buffer.
    fn judge_parallel_parts(&self, g: &ParallelGrasp, r: &Rotation3<f32>) -> Option<Rejection> {
        let jaw = &self.gripper.jaw;
        let [left, right] = jaw.fingers(g.width, g.depth);
        // The palm and the corridor it sweeps coming in: one box.
        let mut back = jaw.palm(g.width, g.depth);
        back.lo.x -= self.config.approach_standoff_m;
        let parts = [left, right, back];
        let t = g.center.coords;
        if !(finite(&t) && r.matrix().iter().all(|v| v.is_finite()) && g.width.is_finite() && g.depth.is_finite()) {
            return Some(Rejection::BehindSurface);
        }
        if !self.supports.is_empty()
            && parts.iter().any(|b| b.placed_corners(&t, r).iter().any(|c| self.supports.blocks_gripper(&[c.x, c.y, c.z])))
        {
            return Some(Rejection::BelowSupport);
        }
        let image = self.image.as_ref()?;
        let tolerance = self.config.tolerance_m;
        let behind = |w: &Vector3<f32>| image.depth_behind(&[w.x, w.y, w.z]).is_some_and(|d| d > tolerance);
        parts.iter().any(|b| b.any_exit_face_point(&t, r, self.config.sample_spacing_m, behind)).then_some(Rejection::BehindSurface)
    }

    pub fn judge_vacuum(&self, g: &VacuumGrasp) -> Option<Rejection> {
        let contact = [g.contact.x, g.contact.y, g.contact.z];
        if !self.supports.is_empty() && self.supports.holds_point(&contact) {
            return Some(Rejection::OnSupport);
        }
        let Some(r) = g.cup_rotation() else {
            return Some(Rejection::BehindSurface);
        };
        let (cup, c) = (&self.gripper.cup, g.contact.coords);
        let (lip, standoff) = (self.config.lip_clearance_m, self.config.approach_standoff_m);
        if !finite(&c) {
            return Some(Rejection::BehindSurface);
        }
        // The cup and stem reach lowest on an end disc's rim; behind a surface, at a point
        // where a camera ray leaves the body.
        if !self.supports.is_empty() && cup.placed_end_discs(&c, &r, lip, standoff).iter().any(|d| self.supports.blocks_disc(d)) {
            return Some(Rejection::BelowSupport);
        }
        let image = self.image.as_ref()?;
        let tolerance = self.config.tolerance_m;
        let behind = |w: &Vector3<f32>| image.depth_behind(&[w.x, w.y, w.z]).is_some_and(|d| d > tolerance);
        cup.any_exit_point(&c, &r, lip, standoff, self.config.sample_spacing_m, behind).then_some(Rejection::BehindSurface)
    }

    /// Whether any non-support point of the frame lies in `region` (a box of `g`'s frame).
    fn objects_within(&self, region: &BodyBox, g: &ParallelGrasp, r: &Rotation3<f32>) -> bool {
        let Some((tree, points)) = &self.objects else {
            return false;
        };
        let mid = (region.lo + region.hi) * 0.5;
        let half = (region.hi - region.lo) * 0.5;
        let centre = g.center.coords + r * mid;
        let rt = r.inverse();
        let inside = |i: u32| {
            let p = points[i as usize];
            let l = rt * (Vector3::new(p[0], p[1], p[2]) - g.center.coords) - mid;
            (0..3).all(|a| l[a].abs() <= half[a])
        };
        let query = [centre.x, centre.y, centre.z];
        // The point nearest the region's middle settles most grasps in one query: inside the
        // region (a grasp on an object), or farther than the region's corners (none there).
        let Ok(nearest) = tree.knn(&query, 1) else { return false };
        match nearest.first() {
            None => return false,
            Some(n) if inside(n.index) => return true,
            Some(n) if n.dist_sq > half.norm_squared() => return false,
            Some(_) => {}
        }
        let mut found = false;
        let visited = tree.radius_visit(&query, half.norm(), |i, _| found = found || inside(i));
        visited.is_ok() && found
    }
}

fn finite(v: &Vector3<f32>) -> bool {
    v.iter().all(|c| c.is_finite())
}

#[cfg(test)]
mod tests;
