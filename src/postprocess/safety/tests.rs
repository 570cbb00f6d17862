//! Constructed scenes, ray-cast by a pinhole camera at the origin looking along +z: a table
//! at z = 0.6 m and axis-aligned boxes standing on it.

use multigrasp_geometry::Point;
use multigrasp_geometry::camera::CameraIntrinsics;
use multigrasp_geometry::grasp::{ParallelGrasp, VacuumGrasp};
use multigrasp_geometry::gripper::GripperGeometry;
use multigrasp_geometry::nalgebra::{Point3, Vector3};

use super::*;
use crate::frame::{Frame, PlanOptions};
use crate::postprocess::{SupportConfig, Supports};

const TABLE_Z: f32 = 0.6;

/// An axis-aligned box standing on the table.
#[derive(Clone, Copy)]
struct Block {
    lo: [f32; 3],
    hi: [f32; 3],
}

fn block(x: (f32, f32), y: (f32, f32), top: f32) -> Block {
    Block { lo: [x.0, y.0, top], hi: [x.1, y.1, TABLE_Z] }
}

fn camera() -> CameraIntrinsics {
    CameraIntrinsics { width: 400, height: 300, fx: 320.0, fy: 320.0, cx: 199.5, cy: 149.5 }
}

/// Distance along the unit ray `d` to the nearest surface, if any (slab test per box).
fn cast(d: &Vector3<f32>, blocks: &[Block]) -> Option<f32> {
    let mut best = (d.z > 1e-6).then(|| TABLE_Z / d.z);
    for b in blocks {
        let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
        for a in 0..3 {
            let (lo, hi) = (b.lo[a] / d[a], b.hi[a] / d[a]);
            t0 = t0.max(lo.min(hi));
            t1 = t1.min(lo.max(hi));
        }
        if t0 <= t1 && best.is_none_or(|t| t0 < t) {
            best = Some(t0);
        }
    }
    best
}

/// The scene's cloud as the camera sees it, one point per pixel.
fn render(blocks: &[Block]) -> Vec<Point> {
    let k = camera();
    let mut points = Vec::new();
    for v in 0..k.height {
        for u in 0..k.width {
            let d = k.unproject(u as f32, v as f32, 1.0).coords.normalize();
            if let Some(t) = cast(&d, blocks) {
                let p = d * t;
                points.push([p.x, p.y, p.z]);
            }
        }
    }
    points
}

fn frame(points: Vec<Point>, camera: Option<CameraIntrinsics>) -> Frame {
    Frame {
        frame_id: "constructed".into(),
        sequence: 0,
        input_points: points.len(),
        dropped_points: 0,
        points,
        camera_to_base: None,
        camera,
        known_supports: Vec::new(),
        workspace: None,
        options: PlanOptions::with_defaults(10),
    }
}

/// A jaw grasp at `center` approaching along `approach`, closing along x when the approach
/// is vertical (angle 0) or as `angle` turns it.
fn jaw(center: [f32; 3], approach: Vector3<f32>, angle: f32, width: f32, depth: f32) -> ParallelGrasp {
    ParallelGrasp { center: Point3::from(center), approach: approach.normalize(), angle, width, depth, score: 1.0, object_id: None }
}

fn cup(contact: [f32; 3], normal: Vector3<f32>) -> VacuumGrasp {
    VacuumGrasp { contact: Point3::from(contact), normal: normal.normalize(), score: 1.0, object_id: None }
}

/// A jaw grasp approaching along `approach` whose fingers close along `closing` (one of
/// the two in-plane angles 0 and 90 degrees gives it for axis-aligned directions).
fn jaw_closing(center: [f32; 3], approach: Vector3<f32>, closing: Vector3<f32>, width: f32, depth: f32) -> ParallelGrasp {
    let g = jaw(center, approach, 0.0, width, depth);
    let g = if g.closing_axis().dot(&closing).abs() > 0.99 { g } else { jaw(center, approach, std::f32::consts::FRAC_PI_2, width, depth) };
    assert!(g.closing_axis().dot(&closing).abs() > 0.99, "{g:?}");
    g
}

struct Scene {
    frame: Frame,
    supports: Supports,
}

impl Scene {
    fn new(blocks: &[Block], camera: Option<CameraIntrinsics>) -> Scene {
        let points = render(blocks);
        let supports = Supports::of_frame(&points, &[], &SupportConfig::default());
        Scene { frame: frame(points, camera), supports }
    }

    fn check(&self) -> SafetyCheck<'_> {
        SafetyCheck::new(&self.frame, &self.frame.points, &self.supports, FreeSpaceConfig::default(), GripperGeometry::default())
    }
}

/// A 4 cm box on the optical axis (8 cm tall), one off-axis at x = 0.25 m, one beside the
/// first that a side approach would pass through.
fn boxes() -> Vec<Block> {
    vec![block((-0.02, 0.02), (-0.02, 0.02), 0.52), block((0.23, 0.27), (-0.02, 0.02), 0.52), block((-0.10, -0.07), (-0.03, 0.03), 0.50)]
}

#[test]
fn the_table_is_the_one_support_found() {
    let scene = Scene::new(&boxes(), Some(camera()));
    assert_eq!(scene.supports.planes.len(), 1, "{:?}", scene.supports.planes);
    let table = scene.supports.planes[0].plane;
    assert!(table.normal.dot(&-Vector3::z()) > 0.9999 && (table.offset - TABLE_Z).abs() < 1e-3, "{table:?}");
}

#[test]
fn a_clean_top_grasp_is_kept() {
    let scene = Scene::new(&boxes(), Some(camera()));
    let check = scene.check();
    let g = jaw_closing([0.0, 0.0, 0.54], Vector3::z(), Vector3::x(), 0.06, 0.03);
    assert_eq!(check.judge_parallel(&g), None);
    assert_eq!(check.judge_vacuum(&cup([0.0, 0.0, 0.52], -Vector3::z())), None);
}

#[test]
fn jaws_straddling_the_table_are_rejected() {
    let scene = Scene::new(&boxes(), Some(camera()));
    // Approaching sideways along +y 10 cm from every box, closing vertically across the
    // table top: one finger is under the table, and only table is between the jaws.
    let g = jaw_closing([0.1, 0.1, TABLE_Z], Vector3::y(), Vector3::z(), 0.04, 0.02);
    assert_eq!(scene.check().judge_parallel(&g), Some(Rejection::EmptyJaws));
    // Without the emptiness test the finger under the table still rejects it.
    let mut fingers_only = scene.check();
    fingers_only.objects = None;
    assert_eq!(fingers_only.judge_parallel_parts(&g, &g.rotation()), Some(Rejection::BelowSupport));
    // A cup on bare table.
    assert_eq!(scene.check().judge_vacuum(&cup([0.1, 0.1, TABLE_Z], -Vector3::z())), Some(Rejection::OnSupport));
}

#[test]
fn a_finger_behind_a_visible_wall_is_rejected() {
    let scene = Scene::new(&boxes(), Some(camera()));
    let check = scene.check();
    // The off-axis box shows its top and its -x wall; a top-down grasp closing along x puts
    // the far finger in the box's shadow (behind its top, as the camera sees it).
    let g = jaw_closing([0.25, 0.0, 0.54], Vector3::z(), Vector3::x(), 0.06, 0.03);
    assert_eq!(check.judge_parallel(&g), Some(Rejection::BehindSurface));
    // The same grasp on the box on the optical axis sees both fingers.
    let centred = jaw_closing([0.0, 0.0, 0.54], Vector3::z(), Vector3::x(), 0.06, 0.03);
    assert_eq!(check.judge_parallel(&centred), None);
}

#[test]
fn an_approach_through_another_object_is_rejected() {
    let scene = Scene::new(&boxes(), Some(camera()));
    let check = scene.check();
    // Sideways along +x onto the top edge of the centred box (its top face, the part the
    // camera sees, is between the jaws), closing along y: the palm's corridor runs through
    // the tall box beside it.
    let g = jaw_closing([-0.02, 0.0, 0.525], Vector3::x(), Vector3::y(), 0.06, 0.03);
    assert_eq!(check.judge_parallel(&g), Some(Rejection::BehindSurface));
    // Without the tall box the same approach is free.
    let open = Scene::new(&boxes()[..2], Some(camera()));
    assert_eq!(open.check().judge_parallel(&g), None);
}

#[test]
fn a_cloud_without_intrinsics_gives_the_same_verdicts() {
    let exact = Scene::new(&boxes(), Some(camera()));
    let fitted = Scene::new(&boxes(), None);
    let a = exact.check();
    let b = fitted.check();
    assert!(b.image.is_some());
    let grasps = [
        jaw_closing([0.0, 0.0, 0.54], Vector3::z(), Vector3::x(), 0.06, 0.03),
        jaw_closing([0.25, 0.0, 0.54], Vector3::z(), Vector3::x(), 0.06, 0.03),
        jaw_closing([-0.02, 0.0, 0.525], Vector3::x(), Vector3::y(), 0.06, 0.03),
        jaw_closing([0.1, 0.1, TABLE_Z], Vector3::y(), Vector3::z(), 0.04, 0.02),
        jaw_closing([0.1, 0.1, TABLE_Z], Vector3::y(), Vector3::x(), 0.04, 0.02),
    ];
    for g in &grasps {
        assert_eq!(a.judge_parallel(g), b.judge_parallel(g), "{g:?}");
    }
    for c in [cup([0.0, 0.0, 0.52], -Vector3::z()), cup([0.1, 0.1, TABLE_Z], -Vector3::z()), cup([0.25, 0.0, 0.52], -Vector3::z())] {
        assert_eq!(a.judge_vacuum(&c), b.judge_vacuum(&c), "{c:?}");
    }
}

#[test]
fn rejections_are_counted_and_a_check_without_supports_or_image_accepts_all() {
    let scene = Scene::new(&boxes(), Some(camera()));
    let mut check = scene.check();
    assert!(!check.accept_vacuum(&cup([0.1, 0.1, TABLE_Z], -Vector3::z())));
    assert!(check.accept_vacuum(&cup([0.0, 0.0, 0.52], -Vector3::z())));
    assert_eq!(check.vacuum, Rejections { on_support: 1, ..Rejections::default() });
    let none = Supports::none();
    let off = FreeSpaceConfig { enabled: false, ..FreeSpaceConfig::default() };
    let mut open = SafetyCheck::new(&scene.frame, &scene.frame.points, &none, off, GripperGeometry::default());
    assert!(open.accept_vacuum(&cup([0.1, 0.1, TABLE_Z], -Vector3::z())));
    assert!(open.accept_parallel(&jaw_closing([0.25, 0.0, 0.54], Vector3::z(), Vector3::x(), 0.06, 0.03)));
}

/// The first violation among `points`: per point, the supports (cheaper), then the
/// z-buffer.
fn judge_body(check: &SafetyCheck<'_>, points: impl Iterator<Item = Vector3<f32>>) -> Option<Rejection> {
    for w in points {
        let p = [w.x, w.y, w.z];
        if !finite(&w) {
            return Some(Rejection::BehindSurface);
        }
        if check.supports.blocks_gripper(&p) {
            return Some(Rejection::BelowSupport);
        }
        if let Some(image) = &check.image
            && image.depth_behind(&p).is_some_and(|d| d > check.config.tolerance_m)
        {
            return Some(Rejection::BehindSurface);
        }
    }
    None
}

/// Reference: every face sample of every part (fingers, palm, corridor) against the supports
/// and the z-buffer, point by point.
fn judge_all_face_samples(check: &SafetyCheck<'_>, g: &ParallelGrasp) -> Option<Rejection> {
    let jaw = &check.gripper.jaw;
    let spacing = check.config.sample_spacing_m;
    let mut local = Vec::new();
    for part in jaw.fingers(g.width, g.depth) {
        part.sample(spacing, &mut local);
    }
    jaw.palm(g.width, g.depth).sample(spacing, &mut local);
    jaw.approach_corridor(g.width, g.depth, check.config.approach_standoff_m).sample(spacing, &mut local);
    let r = g.rotation();
    let support = local.iter().map(|l| g.center.coords + r * l).any(|w| check.supports.blocks_gripper(&[w.x, w.y, w.z]));
    if support {
        return Some(Rejection::BelowSupport);
    }
    judge_body(check, local.iter().map(|l| g.center.coords + r * l))
}

#[test]
fn corners_and_exit_faces_agree_with_every_face_sample() {
    use rand::{Rng, SeedableRng};
    let scene = Scene::new(&boxes(), Some(camera()));
    let check = scene.check();
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let (mut compared, mut rejected, mut missed) = (0, 0, 0);
    for _ in 0..600 {
        let center = [rng.random_range(-0.15..0.3), rng.random_range(-0.1..0.1), rng.random_range(0.45..0.62)];
        let approach = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-0.2..1.0));
        let g = jaw(center, approach, rng.random_range(0.0..3.1), rng.random_range(0.01..0.08), rng.random_range(0.01..0.04));
        let fast = check.judge_parallel_parts(&g, &g.rotation());
        let full = judge_all_face_samples(&check, &g);
        // The support verdict is exact (a box is lowest at a corner); the exit faces' samples
        // are a subset of all faces', so a rejection by them is one by all samples.
        assert_eq!(fast == Some(Rejection::BelowSupport), full == Some(Rejection::BelowSupport), "{g:?}");
        if fast.is_some() {
            assert!(full.is_some(), "{g:?}");
        }
        missed += usize::from(fast.is_none() && full.is_some());
        rejected += usize::from(full.is_some());
        compared += 1;
    }
    // A front-face sample behind a surface that no exit-face sample sees is a sampling
    // artefact at a silhouette: rare.
    assert!(rejected > 100 && compared - rejected > 100, "{rejected} of {compared} rejected");
    assert!(missed * 50 <= rejected, "{missed} of {rejected} rejections missed");
}

#[test]
fn the_between_the_jaws_query_agrees_with_a_scan_of_every_point() {
    use rand::{Rng, SeedableRng};
    let scene = Scene::new(&boxes(), Some(camera()));
    let check = scene.check();
    let (_, points) = check.objects.as_ref().expect("non-support points");
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    let (mut with, mut without) = (0, 0);
    for k in 0..400 {
        // Half about an object point (near or off its surface), half anywhere.
        let center = if k % 2 == 0 {
            let p = points[rng.random_range(0..points.len())];
            [p[0] + rng.random_range(-0.03..0.03), p[1] + rng.random_range(-0.03..0.03), p[2] + rng.random_range(-0.03..0.03)]
        } else {
            [rng.random_range(-0.15..0.3), rng.random_range(-0.1..0.1), rng.random_range(0.45..0.62)]
        };
        let approach = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-0.2..1.0));
        let g = jaw(center, approach, rng.random_range(0.0..3.1), rng.random_range(0.01..0.08), rng.random_range(0.01..0.04));
        let region = check.gripper.jaw.closing_region(g.width, g.depth);
        let r = g.rotation();
        let scan = points.iter().any(|p| {
            let l = r.inverse() * (Vector3::new(p[0], p[1], p[2]) - g.center.coords);
            (0..3).all(|a| l[a] >= region.lo[a] - 1e-6 && l[a] <= region.hi[a] + 1e-6)
        });
        assert_eq!(check.objects_within(&region, &g, &r), scan, "{g:?}");
        if scan {
            with += 1;
        } else {
            without += 1;
        }
    }
    assert!(with > 50 && without > 50, "{with} with points, {without} without");
}

#[test]
fn end_discs_and_exit_points_agree_with_every_cup_sample() {
    use rand::{Rng, SeedableRng};
    let scene = Scene::new(&boxes(), Some(camera()));
    let check = scene.check();
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let (mut rejected, mut missed) = (0, 0);
    for _ in 0..600 {
        let contact = [rng.random_range(-0.15..0.3), rng.random_range(-0.1..0.1), rng.random_range(0.48..0.61)];
        let normal = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..0.2));
        let g = cup(contact, normal);
        let fast = check.judge_vacuum(&g);
        // Reference: every sample of the cup against the supports and the z-buffer.
        let r = g.cup_rotation().unwrap();
        let mut local = Vec::new();
        check.gripper.cup.sample(check.config.lip_clearance_m, check.config.approach_standoff_m, check.config.sample_spacing_m, &mut local);
        let full = if check.supports.holds_point(&contact) {
            Some(Rejection::OnSupport)
        } else if local.iter().any(|l| {
            let w = g.contact.coords + r * l;
            check.supports.blocks_gripper(&[w.x, w.y, w.z])
        }) {
            Some(Rejection::BelowSupport)
        } else {
            judge_body(&check, local.iter().map(|l| g.contact.coords + r * l))
        };
        if full == Some(Rejection::BelowSupport) {
            // The discs are exact where the ring's 12 samples are not: never more lenient.
            assert_eq!(fast, Some(Rejection::BelowSupport), "{g:?}");
        }
        if fast == Some(Rejection::BehindSurface) {
            assert!(full.is_some(), "{g:?}");
        }
        missed += usize::from(fast.is_none() && full.is_some());
        rejected += usize::from(full.is_some());
    }
    assert!(rejected > 100, "{rejected} rejected");
    assert!(missed * 50 <= rejected, "{missed} of {rejected} rejections missed");
}
