//! Model-free cup fit of a vacuum grasp against the observed cloud: suctionnetAPI's seal
//! test (the cup's lip must rest on the surface all the way round, close to one plane, with
//! nothing poking into the cup) evaluated on the points the camera saw instead of a mesh.
//! A lip sector without observed surface means the part ends there (an edge, a hole, a
//! tube narrower than the cup) or drops away out of the lip's reach.

use multigrasp_geometry::Point;
use multigrasp_geometry::grasp::VacuumGrasp;
use multigrasp_geometry::gripper::CupGeometry;
use multigrasp_geometry::nalgebra::{Matrix3, Vector3};
use multigrasp_geometry::neighbors::KdTree;
use serde::{Deserialize, Serialize};

/// Tolerances of the fit (the cup's radius is the shared `CupGeometry`). The lip and poke sizes are suctionnetAPI's (1 cm ring,
/// 5 mm poke); the flatness bound is the one its seal score needs to clear the cell's
/// success threshold (exp(−10⁵ · var) ≥ 0.4 ⇔ RMS ≤ 3 mm) plus the camera's depth noise.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SealCheckConfig {
    /// Reject vacuum grasps whose cup does not fit the observed surface.
    pub enabled: bool,
    /// Points from this far inside the lip circle to `lip_outside_m` outside it (radially,
    /// in the tangent plane) carry the lip, m. The band reaches farther out than in: the
    /// surface must extend at least to the lip in every sector.
    pub lip_inside_m: f32,
    pub lip_outside_m: f32,
    /// Angular sectors of the lip; each must hold at least one observed point.
    pub lip_sectors: u32,
    /// Only points within this distance of the tangent plane (along the normal) can carry
    /// the lip; a sector whose surface lies farther away is empty (it drops away), m.
    pub lip_height_window_m: f32,
    /// Largest RMS distance of the lip points from their least-squares plane, metres.
    pub max_lip_rms_m: f32,
    /// Surface inside the lip higher than the lip's plane by more than this breaks the seal, m.
    pub max_poke_m: f32,
}

impl Default for SealCheckConfig {
    fn default() -> Self {
        SealCheckConfig {
            enabled: true,
            lip_inside_m: 0.0015,
            lip_outside_m: 0.0025,
            lip_sectors: 12,
            lip_height_window_m: 0.01,
            max_lip_rms_m: 0.0032,
            max_poke_m: 0.005,
        }
    }
}

impl SealCheckConfig {
    /// Checks the ranges: `Err((field, reason))` names the first bad field.
    pub fn validate(&self, cup: &CupGeometry) -> Result<(), (&'static str, String)> {
        for (field, v) in [
            ("vacuum_seal.lip_inside_m", self.lip_inside_m),
            ("vacuum_seal.lip_outside_m", self.lip_outside_m),
            ("vacuum_seal.lip_height_window_m", self.lip_height_window_m),
            ("vacuum_seal.max_lip_rms_m", self.max_lip_rms_m),
            ("vacuum_seal.max_poke_m", self.max_poke_m),
        ] {
            super::positive(field, v)?;
        }
        if self.lip_inside_m >= cup.cup_radius_m {
            return Err((
                "vacuum_seal.lip_inside_m",
                format!("must be below gripper.cup.cup_radius_m ({}), got {}", cup.cup_radius_m, self.lip_inside_m),
            ));
        }
        if !(3..=360).contains(&self.lip_sectors) {
            return Err(("vacuum_seal.lip_sectors", format!("must be within [3, 360], got {}", self.lip_sectors)));
        }
        Ok(())
    }
}

impl SealCheckConfig {
    /// Farthest a point can be from the contact and still matter, metres.
    fn reach(&self, cup_radius_m: f32) -> f32 {
        (cup_radius_m + self.lip_outside_m).hypot(self.lip_height_window_m)
    }
}

/// The points within `reach` of some grasp's contact, and some more: every point in the
/// grid cells (`reach` wide) around the contacts' cells.
fn near(points: &[Point], grasps: &[VacuumGrasp], reach: f32) -> Vec<Point> {
    let contacts: Vec<[f32; 3]> =
        grasps.iter().map(|g| [g.contact.x, g.contact.y, g.contact.z]).filter(|c| c.iter().all(|x| x.is_finite())).collect();
    if contacts.is_empty() || !(reach.is_finite() && reach > 0.0) {
        return Vec::new();
    }
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for c in &contacts {
        for a in 0..3 {
            lo[a] = lo[a].min(c[a] - 2.0 * reach);
            hi[a] = hi[a].max(c[a] + 2.0 * reach);
        }
    }
    let dims: Vec<usize> = (0..3).map(|a| ((hi[a] - lo[a]) / reach).ceil() as usize + 1).collect();
    let cells = dims.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
    let Some(cells) = cells.filter(|&n| n <= MAX_GRID_CELLS) else {
        return points.to_vec();
    };
    let cell_of = |p: &[f32; 3]| -> Option<usize> {
        let mut idx = 0usize;
        for a in 0..3 {
            let t = (p[a] - lo[a]) / reach;
            if !(t >= 0.0 && (t as usize) < dims[a]) {
                return None;
            }
            idx = idx * dims[a] + t as usize;
        }
        Some(idx)
    };
    let mut wanted = vec![false; cells];
    for c in &contacts {
        for dx in [-reach, 0.0, reach] {
            for dy in [-reach, 0.0, reach] {
                for dz in [-reach, 0.0, reach] {
                    if let Some(i) = cell_of(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                        wanted[i] = true;
                    }
                }
            }
        }
    }
    points.iter().filter(|p| cell_of(p).is_some_and(|i| wanted[i])).copied().collect()
}

/// The observed cloud around the grasps to check, indexed once per frame and queried per
/// grasp.
pub struct SealCheck {
    config: SealCheckConfig,
    cup_radius_m: f32,
    points: Vec<Point>,
    tree: Option<KdTree>,
}

/// Largest occupancy grid `near` builds, cells (4 MiB of flags); a wider spread of grasps
/// indexes the whole cloud instead.
const MAX_GRID_CELLS: usize = 1 << 22;

impl SealCheck {
    /// Indexes the points of `points` that a cup at any of `grasps` can reach: indexing a
    /// whole 228 000-point frame cost several times the grasps' neighbourhoods.
    pub fn new(points: &[Point], grasps: &[VacuumGrasp], config: SealCheckConfig, cup: &CupGeometry) -> Self {
        let cup_radius_m = cup.cup_radius_m;
        let points = near(points, grasps, config.reach(cup_radius_m));
        let tree = KdTree::new(&points).ok();
        SealCheck { config, cup_radius_m, points, tree }
    }

    /// Whether the cup of `g` would seal on the observed surface; `g` must be one of the
    /// grasps given to `new` (only their neighbourhoods are indexed).
    pub fn fits(&self, g: &VacuumGrasp) -> bool {
        let Some(tree) = &self.tree else {
            return false;
        };
        let c = &self.config;
        let n = g.normal.normalize();
        if !n.iter().all(|x| x.is_finite()) {
            return false;
        }
        let u = if n.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        let u = (u - n * n.dot(&u)).normalize();
        let v = n.cross(&u);
        // `validate` keeps it ≥ 3; a config built in code without it must not index out of range.
        let sectors = (c.lip_sectors as usize).max(3);
        let mut filled = vec![false; sectors];
        // Least-squares plane h = k0 + k1 a + k2 b through the lip points (tangent-plane
        // coordinates a, b; height h along the normal).
        let mut ata = Matrix3::<f64>::zeros();
        let mut atb = Vector3::<f64>::zeros();
        let mut lip: Vec<[f32; 3]> = Vec::new();
        let mut inner: Vec<[f32; 3]> = Vec::new();
        let centre = [g.contact.x, g.contact.y, g.contact.z];
        let reach = c.reach(self.cup_radius_m);
        let visited = tree.radius_visit(&centre, reach, |i, _| {
            let p = self.points[i as usize];
            let d = Vector3::new(p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]);
            let (a, b, h) = (d.dot(&u), d.dot(&v), d.dot(&n));
            let rho = (a * a + b * b).sqrt();
            if h.abs() > c.lip_height_window_m || rho > self.cup_radius_m + c.lip_outside_m {
                return;
            }
            if rho >= self.cup_radius_m - c.lip_inside_m {
                let t = b.atan2(a).rem_euclid(std::f32::consts::TAU);
                let k = ((t / std::f32::consts::TAU * sectors as f32) as usize).min(sectors - 1);
                filled[k] = true;
                let row = Vector3::new(1.0, a as f64, b as f64);
                ata += row * row.transpose();
                atb += row * h as f64;
                lip.push([a, b, h]);
            } else {
                inner.push([a, b, h]);
            }
        });
        if visited.is_err() || !filled.iter().all(|&f| f) {
            return false;
        }
        let Some(k) = ata.lu().solve(&atb) else {
            return false;
        };
        let plane = |a: f32, b: f32| (k[0] + k[1] * a as f64 + k[2] * b as f64) as f32;
        let var = lip.iter().map(|&[a, b, h]| ((h - plane(a, b)) as f64).powi(2)).sum::<f64>() / lip.len() as f64;
        if var.sqrt() as f32 > c.max_lip_rms_m {
            return false;
        }
        inner.iter().all(|&[a, b, h]| h - plane(a, b) <= c.max_poke_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use multigrasp_geometry::nalgebra::Point3;

    /// A grid of points on z = `z` over [x0, x1] × [y0, y1], 1 mm apart (camera at the origin
    /// looking down +z, so the surface normal towards the camera is −z).
    fn patch(x0: f32, x1: f32, y0: f32, y1: f32, z: f32) -> Vec<Point> {
        let mut pts = Vec::new();
        let (nx, ny) = (((x1 - x0) / 0.001).round() as i32, ((y1 - y0) / 0.001).round() as i32);
        for i in 0..=nx {
            for j in 0..=ny {
                pts.push([x0 + i as f32 * 0.001, y0 + j as f32 * 0.001, z]);
            }
        }
        pts
    }

    fn cup_at(x: f32, y: f32, z: f32) -> VacuumGrasp {
        VacuumGrasp { contact: Point3::new(x, y, z), normal: -Vector3::z(), score: 1.0, object_id: None }
    }

    fn fits(points: &[Point], g: &VacuumGrasp) -> bool {
        SealCheck::new(
            points,
            std::slice::from_ref(g),
            SealCheckConfig { enabled: true, ..SealCheckConfig::default() },
            &CupGeometry::default(),
        )
        .fits(g)
    }

    #[test]
    fn a_flat_face_seals_and_its_edge_does_not() {
        let face = patch(-0.05, 0.05, -0.05, 0.05, 0.5);
        assert!(fits(&face, &cup_at(0.0, 0.0, 0.5)));
        // 5 mm from the edge: half the lip hangs over nothing.
        assert!(!fits(&face, &cup_at(0.045, 0.0, 0.5)));
        // 13 mm from the edge: the whole lip is on the face.
        assert!(fits(&face, &cup_at(0.037, 0.0, 0.5)));
    }

    #[test]
    fn a_step_under_the_lip_breaks_the_seal_only_when_the_lip_cannot_reach_across() {
        let step = |depth: f32| {
            let mut pts = patch(-0.05, 0.0, -0.05, 0.05, 0.5);
            pts.extend(patch(0.001, 0.05, -0.05, 0.05, 0.5 + depth));
            fits(&pts, &cup_at(0.0, 0.0, 0.5))
        };
        // 2 cm down (a box beside a lower one): half the lip finds no surface in its window.
        assert!(!step(0.02));
        // 8 mm: the lip is off its plane by 0.22 × 8 = 1.7 mm RMS, within the bound, as
        // suctionnetAPI's ring seals across it too; 1 mm is flat.
        assert!(step(0.008));
        assert!(step(0.001));
    }

    #[test]
    fn a_tilted_plane_seals_and_a_bar_narrower_than_the_cup_does_not() {
        // 30° tilt about y: z = 0.5 + tan(30°) x, the cup along that plane's normal.
        let t = 30f32.to_radians().tan();
        let pts: Vec<Point> = patch(-0.05, 0.05, -0.05, 0.05, 0.0).into_iter().map(|[x, y, _]| [x, y, 0.5 + t * x]).collect();
        let normal = -Vector3::new(-t, 0.0, 1.0).normalize();
        let g = VacuumGrasp { contact: Point3::new(0.0, 0.0, 0.5), normal, score: 1.0, object_id: None };
        assert!(fits(&pts, &g));
        // A 14 mm-wide bar: the lip (2 cm across) leaves it on both sides.
        let bar = patch(-0.05, 0.05, -0.007, 0.007, 0.5);
        assert!(!fits(&bar, &cup_at(0.0, 0.0, 0.5)));
    }

    #[test]
    fn a_bump_inside_the_cup_breaks_the_seal() {
        let mut pts: Vec<Point> = patch(-0.05, 0.05, -0.05, 0.05, 0.5);
        // A knob 6 mm tall (towards the camera: smaller z) at the cup's centre.
        pts.retain(|p| p[0].hypot(p[1]) > 0.003);
        pts.extend(patch(-0.002, 0.002, -0.002, 0.002, 0.494));
        assert!(!fits(&pts, &cup_at(0.0, 0.0, 0.5)));
    }

    #[test]
    fn the_neighbourhood_index_keeps_every_point_a_cup_can_reach() {
        // Pseudo-random points in a 40 cm cube and 30 contacts; brute force decides.
        let mut state = 12345u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32 * 0.4 - 0.2
        };
        let points: Vec<Point> = (0..20_000).map(|_| [next(), next(), 0.5 + next()]).collect();
        let grasps: Vec<VacuumGrasp> = (0..30).map(|_| cup_at(next(), next(), 0.5 + next())).collect();
        let reach = SealCheckConfig::default().reach(CupGeometry::default().cup_radius_m);
        let kept = near(&points, &grasps, reach);
        let within = |p: &Point| grasps.iter().any(|g| (Point3::from(*p) - g.contact).norm() <= reach);
        let needed = points.iter().filter(|p| within(p)).count();
        assert!(needed > 0);
        assert_eq!(kept.iter().filter(|p| within(p)).count(), needed);
        assert!(kept.len() < points.len() / 2, "kept {} of {}", kept.len(), points.len());
        assert!(near(&points, &[], reach).is_empty());
    }

    #[test]
    fn an_empty_cloud_or_a_bad_normal_never_fits() {
        assert!(!fits(&[], &cup_at(0.0, 0.0, 0.5)));
        let face = patch(-0.05, 0.05, -0.05, 0.05, 0.5);
        let g = VacuumGrasp { normal: Vector3::zeros(), ..cup_at(0.0, 0.0, 0.5) };
        assert!(!fits(&face, &g));
    }
}
