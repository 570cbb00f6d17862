//! The dimensions of the cell's two end-effectors, written once: the server's collision and
//! free-space checks and the simulated arm all read them from here.
//!
//! Jaw frame (graspnetAPI): x along the approach with the grasp centre at 0 and the
//! fingertips at `depth`, y across the jaws, z along the finger height. Cup frame: the
//! contact at 0, the cup and its stem along the surface normal (towards the camera).

use nalgebra::{Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::grasp::{PARALLEL_GRASP_HEIGHT, PARALLEL_MAX_WIDTH};

/// Parallel-jaw gripper (2F-85 class): two fingers on a palm.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct JawGeometry {
    /// Finger length from the palm to the tip, m (GSNet's collision model; the simulated
    /// arm's fingers reach this far behind their tips).
    pub finger_length_m: f32,
    /// Finger thickness along the closing axis, m.
    pub finger_width_m: f32,
    /// Finger extent along the jaw z axis, m (graspnetAPI's fixed grasp height).
    pub finger_height_m: f32,
    /// Palm thickness along the approach, behind the fingers, m.
    pub palm_thickness_m: f32,
    /// Largest opening, m.
    pub max_opening_m: f32,
}

impl Default for JawGeometry {
    fn default() -> Self {
        JawGeometry {
            finger_length_m: 0.06,
            finger_width_m: 0.01,
            finger_height_m: PARALLEL_GRASP_HEIGHT,
            palm_thickness_m: 0.01,
            max_opening_m: PARALLEL_MAX_WIDTH,
        }
    }
}

/// Suction cup on a stem.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CupGeometry {
    /// Radius of the cup's lip, m (suctionnetAPI's 1 cm ring).
    pub cup_radius_m: f32,
    /// The cup reaches this far along the normal from the contact, where the stem starts, m.
    pub cup_height_m: f32,
    pub stem_radius_m: f32,
    /// The stem ends this far along the normal from the contact, m (suctionnetAPI's
    /// collision cylinder: radius 1 cm from 1 to 10 cm).
    pub stem_end_m: f32,
}

impl Default for CupGeometry {
    fn default() -> Self {
        CupGeometry { cup_radius_m: 0.01, cup_height_m: 0.01, stem_radius_m: 0.01, stem_end_m: 0.1 }
    }
}

/// Both end-effectors of the tool changer.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GripperGeometry {
    pub jaw: JawGeometry,
    pub cup: CupGeometry,
}

impl GripperGeometry {
    /// `Err((field, reason))` names the first dimension that is not finite and positive, or
    /// a stem that ends inside the cup.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let j = &self.jaw;
        let c = &self.cup;
        for (field, v) in [
            ("gripper.jaw.finger_length_m", j.finger_length_m),
            ("gripper.jaw.finger_width_m", j.finger_width_m),
            ("gripper.jaw.finger_height_m", j.finger_height_m),
            ("gripper.jaw.palm_thickness_m", j.palm_thickness_m),
            ("gripper.jaw.max_opening_m", j.max_opening_m),
            ("gripper.cup.cup_radius_m", c.cup_radius_m),
            ("gripper.cup.cup_height_m", c.cup_height_m),
            ("gripper.cup.stem_radius_m", c.stem_radius_m),
            ("gripper.cup.stem_end_m", c.stem_end_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err((field, format!("must be finite and positive, got {v}")));
            }
        }
        if c.stem_end_m <= c.cup_height_m {
            return Err(("gripper.cup.stem_end_m", format!("must exceed cup_height_m ({}), got {}", c.cup_height_m, c.stem_end_m)));
        }
        Ok(())
    }
}

/// Most samples along one axis of a body: a body many times the gripper's size (a corrupt
/// grasp width) is sampled coarser rather than for ever.
const MAX_SAMPLE_STEPS: usize = 256;

/// A box in a gripper frame, `lo` < `hi` on every axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyBox {
    pub lo: Vector3<f32>,
    pub hi: Vector3<f32>,
}

impl BodyBox {
    /// Grid points on the box's faces, at most `spacing` apart on each axis. The faces are
    /// enough for the checks that use them: a box reaches below a plane at a corner, and a
    /// box point behind an observed surface has a face point behind it too (the exit of its
    /// camera ray from the box).
    pub fn sample(&self, spacing: f32, out: &mut Vec<Vector3<f32>>) {
        let steps = |a: usize| (((self.hi[a] - self.lo[a]) / spacing).ceil() as usize).clamp(1, MAX_SAMPLE_STEPS);
        let (nx, ny, nz) = (steps(0), steps(1), steps(2));
        for i in 0..=nx {
            for j in 0..=ny {
                for k in 0..=nz {
                    let on_face = i == 0 || i == nx || j == 0 || j == ny || k == 0 || k == nz;
                    if !on_face {
                        continue;
                    }
                    let t = Vector3::new(i as f32 / nx as f32, j as f32 / ny as f32, k as f32 / nz as f32);
                    out.push(self.lo + (self.hi - self.lo).component_mul(&t));
                }
            }
        }
    }
}

impl BodyBox {
    /// The eight corners of the box placed at `origin + rotation * local`.
    pub fn placed_corners(&self, origin: &Vector3<f32>, rotation: &Rotation3<f32>) -> [Vector3<f32>; 8] {
        std::array::from_fn(|i| {
            let local = Vector3::new(
                if i & 1 == 0 { self.lo.x } else { self.hi.x },
                if i & 2 == 0 { self.lo.y } else { self.hi.y },
                if i & 4 == 0 { self.lo.z } else { self.hi.z },
            );
            origin + rotation * local
        })
    }

    /// Grid points, at most `spacing` apart, on the faces of the box placed at
    /// `origin + rotation * local` through which rays from the camera (at the zero of the
    /// placed frame) leave it, until `stop` returns `true`; whether it did. A box point behind
    /// an observed surface has its ray's exit point behind it too, so these faces carry the
    /// free-space test with about half the samples of all faces (all six with the camera inside).
    pub fn any_exit_face_point(
        &self,
        origin: &Vector3<f32>,
        rotation: &Rotation3<f32>,
        spacing: f32,
        mut stop: impl FnMut(&Vector3<f32>) -> bool,
    ) -> bool {
        let size = self.hi - self.lo;
        let steps = |a: usize| ((size[a] / spacing).ceil() as usize).clamp(1, MAX_SAMPLE_STEPS);
        for a in 0..3 {
            let (b, c) = ((a + 1) % 3, (a + 2) % 3);
            let axis = |k: usize| rotation * Vector3::ith(k, 1.0);
            let (nb, nc) = (steps(b), steps(c));
            let (db, dc) = (axis(b) * (size[b] / nb as f32), axis(c) * (size[c] / nc as f32));
            for high in [false, true] {
                let mut corner = self.lo;
                if high {
                    corner[a] = self.hi[a];
                }
                let start = origin + rotation * corner;
                let outward = if high { axis(a) } else { -axis(a) };
                // A ray from the camera leaves through this face when the face looks away from it.
                if outward.dot(&start) <= 0.0 {
                    continue;
                }
                for i in 0..=nb {
                    let row = start + db * i as f32;
                    for j in 0..=nc {
                        if stop(&(row + dc * j as f32)) {
                            return true;
                        }
                    }
                }
            }
        }
        false
    }
}

impl JawGeometry {
    /// The two fingers of a grasp of opening `width` and depth `depth`, jaw frame.
    pub fn fingers(&self, width: f32, depth: f32) -> [BodyBox; 2] {
        let (half_w, half_h) = (0.5 * width, 0.5 * self.finger_height_m);
        let x = (depth - self.finger_length_m, depth);
        let outer = half_w + self.finger_width_m;
        [
            BodyBox { lo: Vector3::new(x.0, -outer, -half_h), hi: Vector3::new(x.1, -half_w, half_h) },
            BodyBox { lo: Vector3::new(x.0, half_w, -half_h), hi: Vector3::new(x.1, outer, half_h) },
        ]
    }

    /// The palm behind the fingers.
    pub fn palm(&self, width: f32, depth: f32) -> BodyBox {
        let x1 = depth - self.finger_length_m;
        let outer = 0.5 * width + self.finger_width_m;
        let half_h = 0.5 * self.finger_height_m;
        BodyBox { lo: Vector3::new(x1 - self.palm_thickness_m, -outer, -half_h), hi: Vector3::new(x1, outer, half_h) }
    }

    /// The space between the open fingers, where the object must be.
    pub fn closing_region(&self, width: f32, depth: f32) -> BodyBox {
        let half_h = 0.5 * self.finger_height_m;
        BodyBox { lo: Vector3::new(depth - self.finger_length_m, -0.5 * width, -half_h), hi: Vector3::new(depth, 0.5 * width, half_h) }
    }

    /// The corridor the palm and fingers sweep while the arm comes in from `standoff` back
    /// along the approach.
    pub fn approach_corridor(&self, width: f32, depth: f32, standoff: f32) -> BodyBox {
        let palm = self.palm(width, depth);
        BodyBox { lo: Vector3::new(palm.lo.x - standoff, palm.lo.y, palm.lo.z), hi: Vector3::new(palm.lo.x, palm.hi.y, palm.hi.z) }
    }
}

impl CupGeometry {
    /// Points on the cup's and stem's mantles and axis from `lip_clearance` above the contact
    /// up to `standoff` past the stem's end (the way the cup comes in), at most `spacing`
    /// apart along the axis. Cup frame: z along the normal.
    pub fn sample(&self, lip_clearance: f32, standoff: f32, spacing: f32, out: &mut Vec<Vector3<f32>>) {
        for (h, r) in self.levels(lip_clearance, standoff, spacing) {
            out.push(Vector3::new(0.0, 0.0, h));
            out.extend(RING.iter().map(|(c, s)| Vector3::new(r * c, r * s, h)));
        }
    }

    /// The sampled levels along the axis: (height above the contact, radius there).
    fn levels(&self, lip_clearance: f32, standoff: f32, spacing: f32) -> impl ExactSizeIterator<Item = (f32, f32)> + use<'_> {
        let top = self.stem_end_m + standoff;
        let steps = (((top - lip_clearance) / spacing).ceil() as usize).clamp(1, MAX_SAMPLE_STEPS);
        (0..steps + 1).map(move |s| {
            let h = lip_clearance + (top - lip_clearance) * s as f32 / steps as f32;
            (h, if h < self.cup_height_m { self.cup_radius_m } else { self.stem_radius_m })
        })
    }
}

/// √3 / 2.
const HALF_SQRT_3: f32 = 0.866_025_4;
/// The directions of a ring's 12 samples, 30° apart (cos, sin): no trigonometry per grasp.
const RING: [(f32, f32); 12] = [
    (1.0, 0.0),
    (HALF_SQRT_3, 0.5),
    (0.5, HALF_SQRT_3),
    (0.0, 1.0),
    (-0.5, HALF_SQRT_3),
    (-HALF_SQRT_3, 0.5),
    (-1.0, 0.0),
    (-HALF_SQRT_3, -0.5),
    (-0.5, -HALF_SQRT_3),
    (0.0, -1.0),
    (0.5, -HALF_SQRT_3),
    (HALF_SQRT_3, -0.5),
];

/// A disc of a cup's body: its centre, axis (unit) and radius, in the placed frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Disc {
    pub centre: Vector3<f32>,
    pub axis: Vector3<f32>,
    pub radius: f32,
}

impl CupGeometry {
    /// The end discs of the cup's and the stem's cylinders from `lip_clearance` above the
    /// contact to `standoff` past the stem's end, placed at `contact + rotation * local`. A
    /// cylinder reaches lowest below a plane on the rim of an end disc, so these four carry
    /// the support test exactly.
    pub fn placed_end_discs(&self, contact: &Vector3<f32>, rotation: &Rotation3<f32>, lip_clearance: f32, standoff: f32) -> [Disc; 4] {
        let axis = rotation * Vector3::z();
        let disc = |h: f32, radius: f32| Disc { centre: contact + axis * h, axis, radius };
        let cup_top = self.cup_height_m.max(lip_clearance);
        [
            disc(lip_clearance, self.cup_radius_m),
            disc(cup_top, self.cup_radius_m),
            disc(cup_top, self.stem_radius_m),
            disc(self.stem_end_m + standoff, self.stem_radius_m),
        ]
    }

    /// The points of [`CupGeometry::sample`], placed at `contact + rotation * local`, that lie
    /// where camera rays (from the zero of the placed frame) leave the body: the far side of
    /// each ring, and both end caps whole; until `stop` returns `true`; whether it did. A body
    /// point behind an observed surface has its ray's exit behind it too.
    pub fn any_exit_point(
        &self,
        contact: &Vector3<f32>,
        rotation: &Rotation3<f32>,
        lip_clearance: f32,
        standoff: f32,
        spacing: f32,
        mut stop: impl FnMut(&Vector3<f32>) -> bool,
    ) -> bool {
        let (ex, ey, ez) = (rotation * Vector3::x(), rotation * Vector3::y(), rotation * Vector3::z());
        let levels = self.levels(lip_clearance, standoff, spacing);
        let last = levels.len() - 1;
        for (k, (h, r)) in levels.enumerate() {
            let centre = contact + ez * h;
            let end_cap = k == 0 || k == last;
            if end_cap && stop(&centre) {
                return true;
            }
            for (c, s) in RING {
                let radial = ex * c + ey * s;
                let w = centre + radial * r;
                // A ring point whose outward normal faces the camera is where a ray enters.
                if (end_cap || radial.dot(&w) > 0.0) && stop(&w) {
                    return true;
                }
            }
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_samples_cover_the_corners_and_keep_the_spacing() {
        let b = BodyBox { lo: Vector3::new(0.0, 0.0, 0.0), hi: Vector3::new(0.06, 0.01, 0.02) };
        let mut pts = Vec::new();
        b.sample(0.005, &mut pts);
        // 13 × 3 × 5 grid points less the 11 × 1 × 3 inside.
        assert_eq!(pts.len(), 13 * 3 * 5 - 11 * 3);
        assert!(pts.contains(&b.lo) && pts.iter().any(|p| (p - b.hi).norm() < 1e-7));
        assert!(pts.iter().all(|p| (0..3).all(|a| p[a] >= b.lo[a] - 1e-7 && p[a] <= b.hi[a] + 1e-7)));
    }

    #[test]
    fn exit_faces_hold_the_farthest_point_of_every_ray_through_the_box() {
        // Brute force: for rays through the placed box, the farthest box point along each ray
        // (found by marching) lies within one sample spacing of an exit-face sample.
        let b = BodyBox { lo: Vector3::new(-0.03, -0.02, -0.01), hi: Vector3::new(0.03, 0.05, 0.01) };
        let spacing = 0.004;
        for (t, r) in [
            (Vector3::new(0.02, -0.01, 0.6), Rotation3::from_euler_angles(0.3, -0.5, 1.1)),
            (Vector3::new(-0.2, 0.1, 0.4), Rotation3::from_euler_angles(-1.2, 0.2, 0.4)),
            (Vector3::new(0.0, 0.0, 0.0), Rotation3::identity()),
        ] {
            let mut exits = Vec::new();
            b.any_exit_face_point(&t, &r, spacing, |p| {
                exits.push(*p);
                false
            });
            let mut all = Vec::new();
            b.sample(spacing, &mut all);
            if t.norm() == 0.0 {
                // The camera inside the box: every face is an exit face.
                assert!(exits.len() >= all.len());
            } else {
                assert!(exits.len() < all.len() * 3 / 4, "{} of {}", exits.len(), all.len());
            }
            let rt = r.inverse();
            let inside = |w: &Vector3<f32>| {
                let l = rt * (w - t);
                (0..3).all(|a| l[a] >= b.lo[a] - 1e-6 && l[a] <= b.hi[a] + 1e-6)
            };
            for local in &all {
                let w = t + r * local;
                let d = w.normalize();
                let mut s = w.norm();
                while inside(&(d * (s + 1e-4))) {
                    s += 1e-4;
                }
                let far = d * s;
                let nearest = exits.iter().map(|e| (e - far).norm()).fold(f32::INFINITY, f32::min);
                assert!(nearest <= spacing * 0.75 + 1e-4, "ray exit {far:?} is {nearest} from the samples");
            }
        }
    }

    #[test]
    fn placed_corners_bound_the_box() {
        let b = BodyBox { lo: Vector3::new(-0.01, -0.02, -0.03), hi: Vector3::new(0.01, 0.02, 0.03) };
        let (t, r) = (Vector3::new(0.1, 0.2, 0.3), Rotation3::from_euler_angles(0.4, 0.5, 0.6));
        let corners = b.placed_corners(&t, &r);
        let mut pts = Vec::new();
        b.sample(0.005, &mut pts);
        for p in pts {
            let w = t + r * p;
            // Every box point is a convex combination of the corners: its height above any
            // plane is at least the lowest corner's.
            for n in [Vector3::x(), Vector3::new(0.3, -0.4, 0.866).normalize()] {
                assert!(w.dot(&n) >= corners.iter().map(|c| c.dot(&n)).fold(f32::INFINITY, f32::min) - 1e-6);
            }
        }
    }

    #[test]
    fn the_jaw_parts_tile_the_gripper() {
        let j = JawGeometry::default();
        let [left, right] = j.fingers(0.04, 0.02);
        assert_eq!((left.lo.x, left.hi.x), (-0.04, 0.02));
        assert!((right.lo.y - 0.02).abs() < 1e-7 && (right.hi.y - 0.03).abs() < 1e-7);
        let palm = j.palm(0.04, 0.02);
        assert_eq!(palm.hi.x, left.lo.x);
        assert!((palm.lo.x + 0.05).abs() < 1e-7);
        let corridor = j.approach_corridor(0.04, 0.02, 0.1);
        assert!((corridor.lo.x + 0.15).abs() < 1e-6 && corridor.hi.x == palm.lo.x);
        let between = j.closing_region(0.04, 0.02);
        assert_eq!((between.lo.y, between.hi.y), (-0.02, 0.02));
        assert!(GripperGeometry::default().validate().is_ok());
        let mut bad = GripperGeometry::default();
        bad.cup.stem_end_m = 0.005;
        assert_eq!(bad.validate().unwrap_err().0, "gripper.cup.stem_end_m");
    }

    #[test]
    fn end_discs_find_the_lowest_point_of_the_cup_and_exit_points_are_a_far_subset() {
        let c = CupGeometry::default();
        for (t, r) in [
            (Vector3::new(0.02, -0.01, 0.6), Rotation3::from_euler_angles(0.3, -0.5, 1.1)),
            (Vector3::new(-0.2, 0.1, 0.4), Rotation3::from_euler_angles(2.6, 0.2, 0.4)),
        ] {
            let mut all = Vec::new();
            c.sample(0.003, 0.05, 0.005, &mut all);
            let placed: Vec<Vector3<f32>> = all.iter().map(|l| t + r * l).collect();
            // The lowest sample along any direction is no lower than the discs' lowest rim point.
            for n in [Vector3::z(), Vector3::new(0.3, -0.8, 0.5).normalize(), -Vector3::x()] {
                let lowest_disc = c
                    .placed_end_discs(&t, &r, 0.003, 0.05)
                    .iter()
                    .map(|d| d.centre.dot(&n) - d.radius * (1.0 - d.axis.dot(&n).powi(2)).max(0.0).sqrt())
                    .fold(f32::INFINITY, f32::min);
                let lowest_sample = placed.iter().map(|p| p.dot(&n)).fold(f32::INFINITY, f32::min);
                assert!(lowest_disc <= lowest_sample + 1e-6 && lowest_sample - lowest_disc < 0.003, "{lowest_disc} vs {lowest_sample}");
            }
            let mut exits = Vec::new();
            c.any_exit_point(&t, &r, 0.003, 0.05, 0.005, |p| {
                exits.push(*p);
                false
            });
            assert!(exits.len() < placed.len() * 3 / 4 && exits.len() > placed.len() / 3, "{} of {}", exits.len(), placed.len());
            assert!(exits.iter().all(|e| placed.iter().any(|p| (p - e).norm() < 1e-6)));
        }
    }

    #[test]
    fn cup_samples_follow_the_cup_then_the_stem() {
        let c = CupGeometry { stem_radius_m: 0.005, ..CupGeometry::default() };
        let mut pts = Vec::new();
        c.sample(0.002, 0.05, 0.005, &mut pts);
        let radius_at = |h: f32| pts.iter().filter(|p| (p.z - h).abs() < 1e-6).map(|p| p.xy().norm()).fold(0.0f32, f32::max);
        assert!((radius_at(0.002) - 0.01).abs() < 1e-6);
        assert!(pts.iter().all(|p| p.z >= 0.002 - 1e-6 && p.z <= 0.15 + 1e-6));
        assert!((pts.iter().map(|p| p.z).fold(0.0f32, f32::max) - 0.15).abs() < 1e-6);
        assert!(pts.iter().filter(|p| p.z > 0.02).all(|p| p.xy().norm() <= 0.005 + 1e-6));
    }
}
