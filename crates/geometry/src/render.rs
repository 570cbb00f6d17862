//! Pictures of a plan, for people: the cloud seen from its camera with the grasps drawn as
//! grippers and cups (coloured by score) and the switching mask per object, as a PNG; and
//! the same as a coloured PLY mesh (cloud plus gripper bodies) for MeshLab or Open3D.
//!
//! The camera is the frame's origin looking along +z: with intrinsics the picture is what
//! the camera saw, scaled to the picture's width; without, a pinhole fitted to the cloud.

use std::fmt::Write as _;

use nalgebra::{Point3, Rotation3, Vector3};

use crate::Point;
use crate::camera::CameraIntrinsics;
use crate::error::{GeometryError, Result};
use crate::grasp::{GripperKind, ParallelGrasp, VacuumGrasp};
use crate::gripper::{BodyBox, GripperGeometry};
use crate::range_image::tangent_bounds;

/// An RGB colour.
pub type Rgb = [u8; 3];

/// Background of a picture where nothing was seen.
pub const BACKGROUND: Rgb = [255, 255, 255];
/// Points of no object and no support.
const UNCLASSIFIED: Rgb = [150, 150, 150];
const SUPPORT: Rgb = [95, 105, 120];
/// The switching mask: points of an object the parallel jaw should take, and the cup.
const PARALLEL_OBJECT: Rgb = [70, 130, 230];
const VACUUM_OBJECT: Rgb = [240, 150, 40];
/// Segments around a cup's rim.
const RIM_SEGMENTS: usize = 16;
/// Picture margin around a fitted cloud, share of its extent.
const FIT_MARGIN: f32 = 0.04;
/// Points closer to the camera plane than this are not drawn.
const MIN_DEPTH_M: f32 = 1e-3;

/// What a point of the cloud is drawn as.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PointClass {
    /// Background or not classified: grey.
    Other,
    Support,
    /// A point of an object the switching mask gives to this gripper.
    Object(GripperKind),
}

impl PointClass {
    fn colour(self) -> Rgb {
        match self {
            PointClass::Other => UNCLASSIFIED,
            PointClass::Support => SUPPORT,
            PointClass::Object(GripperKind::Parallel) => PARALLEL_OBJECT,
            PointClass::Object(GripperKind::Vacuum) => VACUUM_OBJECT,
        }
    }
}

/// One plan to draw, camera frame.
#[derive(Clone, Copy, Debug)]
pub struct PlanScene<'a> {
    /// The frame's cloud, drawn grey.
    pub cloud: &'a [Point],
    /// Points drawn over the cloud in their class's colour (the planner's points with the
    /// switching mask), when known.
    pub classified: &'a [(Point, PointClass)],
    /// Best first; drawn best on top.
    pub parallel: &'a [ParallelGrasp],
    pub vacuum: &'a [VacuumGrasp],
    pub gripper: GripperGeometry,
}

/// An RGB8 picture, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Picture {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<Rgb>,
}

impl Picture {
    fn new(width: u32, height: u32) -> Picture {
        Picture { width, height, pixels: vec![BACKGROUND; width as usize * height as usize] }
    }

    pub fn get(&self, x: u32, y: u32) -> Option<Rgb> {
        (x < self.width && y < self.height).then(|| self.pixels[y as usize * self.width as usize + x as usize])
    }

    fn put(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && x < self.width as i64 && y < self.height as i64 {
            self.pixels[y as usize * self.width as usize + x as usize] = c;
        }
    }

    /// A two-pixel-wide line; a segment much longer than the picture (a point near the camera
    /// plane) is left out.
    fn line(&mut self, a: (f32, f32), b: (f32, f32), c: Rgb) {
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let steps = dx.abs().max(dy.abs()).ceil();
        if !steps.is_finite() || steps > 4.0 * (self.width + self.height) as f32 {
            return;
        }
        let n = steps.max(1.0) as usize;
        for i in 0..=n {
            let t = i as f32 / n as f32;
            let (x, y) = ((a.0 + dx * t).round() as i64, (a.1 + dy * t).round() as i64);
            self.put(x, y, c);
            self.put(x + 1, y, c);
            self.put(x, y + 1, c);
        }
    }

    /// The picture as PNG bytes.
    pub fn to_png(&self) -> Result<Vec<u8>> {
        let mut out = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut out, self.width, self.height);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let mut writer = enc.write_header().map_err(|e| GeometryError::Encode { format: "png", reason: e.to_string() })?;
            let bytes: Vec<u8> = self.pixels.iter().flatten().copied().collect();
            writer.write_image_data(&bytes).map_err(|e| GeometryError::Encode { format: "png", reason: e.to_string() })?;
        }
        Ok(out)
    }
}

/// The camera a picture `width` pixels wide is drawn through: `camera` scaled to that width,
/// or, without intrinsics, a pinhole fitted to the directions of `cloud` (square pixels,
/// a small margin); `None` when no point lies in front of the camera.
pub fn picture_camera(cloud: &[Point], camera: Option<CameraIntrinsics>, width: u32) -> Option<CameraIntrinsics> {
    let width = width.max(1);
    if let Some(k) = camera {
        let s = width as f32 / k.width.max(1) as f32;
        return Some(CameraIntrinsics {
            width,
            height: ((k.height as f32 * s).round() as u32).max(1),
            fx: k.fx * s,
            fy: k.fy * s,
            cx: (k.cx + 0.5) * s - 0.5,
            cy: (k.cy + 0.5) * s - 0.5,
        });
    }
    let (lo, hi) = tangent_bounds(cloud.iter())?;
    let span = [(hi[0] - lo[0]).max(1e-3), (hi[1] - lo[1]).max(1e-3)];
    let margin = FIT_MARGIN * span[0].max(span[1]);
    let f = width as f32 / (span[0] + 2.0 * margin);
    let height = (((span[1] + 2.0 * margin) * f).round() as u32).clamp(1, 4 * width);
    Some(CameraIntrinsics { width, height, fx: f, fy: f, cx: (margin - lo[0]) * f, cy: (margin - lo[1]) * f })
}

/// Red (lowest score) through yellow to green (highest) over `[lo, hi]`.
fn score_colour(score: f32, lo: f32, hi: f32) -> Rgb {
    let t = if hi > lo { ((score - lo) / (hi - lo)).clamp(0.0, 1.0) } else { 1.0 };
    let (r, g) = if t < 0.5 { (1.0, 2.0 * t) } else { (2.0 * (1.0 - t), 1.0) };
    [(230.0 * r) as u8, (200.0 * g) as u8, 30]
}

fn score_range(scores: impl Iterator<Item = f32>) -> (f32, f32) {
    scores.filter(|s| s.is_finite()).fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), s| (lo.min(s), hi.max(s)))
}

/// The parts of a jaw grasp (two fingers, the palm) in the camera frame, as corner sets.
fn jaw_parts(g: &ParallelGrasp, gripper: &GripperGeometry) -> [[Vector3<f32>; 8]; 3] {
    let r = g.rotation();
    let [left, right] = gripper.jaw.fingers(g.width, g.depth);
    let palm = gripper.jaw.palm(g.width, g.depth);
    [left, right, palm].map(|b: BodyBox| b.placed_corners(&g.center.coords, &r))
}

/// The twelve edges of a box by corner index (bit 0: x, bit 1: y, bit 2: z).
const BOX_EDGES: [(usize, usize); 12] = [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)];
/// The twelve triangles of a box, outward.
const BOX_TRIANGLES: [[usize; 3]; 12] =
    [[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4], [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]];

/// A cup's rim and stem: rings of `RIM_SEGMENTS` points at the contact, where the cup meets
/// the stem, and at the stem's end.
fn cup_rings(g: &VacuumGrasp, gripper: &GripperGeometry) -> [Vec<Vector3<f32>>; 3] {
    let r = g.cup_rotation().unwrap_or_else(Rotation3::identity);
    let c = &gripper.cup;
    let ring = |h: f32, radius: f32| {
        (0..RIM_SEGMENTS)
            .map(|k| {
                let a = std::f32::consts::TAU * k as f32 / RIM_SEGMENTS as f32;
                g.contact.coords + r * Vector3::new(radius * a.cos(), radius * a.sin(), h)
            })
            .collect()
    };
    [ring(0.0, c.cup_radius_m), ring(c.cup_height_m, c.cup_radius_m.max(c.stem_radius_m)), ring(c.stem_end_m, c.stem_radius_m)]
}

/// The plan drawn through `camera`.
pub fn render(scene: &PlanScene<'_>, camera: CameraIntrinsics) -> Picture {
    let mut picture = Picture::new(camera.width, camera.height);
    let project = |p: &Vector3<f32>| camera.project(&Point3::from(*p));
    // Points: a z-buffer, nearest wins, shaded by depth; each point covers a square sized
    // from the density so that a sparse cloud still reads as surfaces.
    let mut depth = vec![f32::INFINITY; picture.pixels.len()];
    let visible = scene.cloud.iter().filter(|p| p[2] > MIN_DEPTH_M).count().max(1);
    let splat = ((picture.pixels.len() as f32 / visible as f32).sqrt().ceil() as i64).clamp(1, 6);
    let (zmin, zmax) =
        scene.cloud.iter().map(|p| p[2]).filter(|z| *z > MIN_DEPTH_M).fold((f32::INFINITY, 0.0f32), |(a, b), z| (a.min(z), b.max(z)));
    let shade = |c: Rgb, z: f32| {
        let t = if zmax > zmin { (z - zmin) / (zmax - zmin) } else { 0.0 };
        let f = 1.0 - 0.45 * t.clamp(0.0, 1.0);
        c.map(|v| (v as f32 * f) as u8)
    };
    // Classified points win over the grey cloud on the same surface (a 2 mm bias).
    let grey = scene.cloud.iter().map(|p| (*p, None));
    let coloured = scene.classified.iter().map(|(p, c)| (*p, Some(*c)));
    for (p, class) in grey.chain(coloured) {
        let Some((u, v)) = project(&Vector3::from(p)) else { continue };
        let z = if class.is_some() { p[2] - 0.002 } else { p[2] };
        let colour = shade(class.map_or(UNCLASSIFIED, PointClass::colour), p[2]);
        let (u0, v0) = (u.round() as i64 - splat / 2, v.round() as i64 - splat / 2);
        for y in v0..v0 + splat {
            for x in u0..u0 + splat {
                if x < 0 || y < 0 || x >= camera.width as i64 || y >= camera.height as i64 {
                    continue;
                }
                let i = y as usize * camera.width as usize + x as usize;
                if z < depth[i] {
                    depth[i] = z;
                    picture.pixels[i] = colour;
                }
            }
        }
    }
    // Grasps over the cloud, worst first so the best is on top.
    let (lo, hi) = score_range(scene.vacuum.iter().map(|g| g.score));
    for g in scene.vacuum.iter().rev() {
        let colour = score_colour(g.score, lo, hi);
        let rings = cup_rings(g, &scene.gripper);
        for ring in &rings {
            for k in 0..RIM_SEGMENTS {
                if let (Some(a), Some(b)) = (project(&ring[k]), project(&ring[(k + 1) % RIM_SEGMENTS])) {
                    picture.line(a, b, colour);
                }
            }
        }
        for k in (0..RIM_SEGMENTS).step_by(RIM_SEGMENTS / 4) {
            for pair in rings.windows(2) {
                if let (Some(a), Some(b)) = (project(&pair[0][k]), project(&pair[1][k])) {
                    picture.line(a, b, colour);
                }
            }
        }
    }
    let (lo, hi) = score_range(scene.parallel.iter().map(|g| g.score));
    for g in scene.parallel.iter().rev() {
        let colour = score_colour(g.score, lo, hi);
        for corners in jaw_parts(g, &scene.gripper) {
            for (a, b) in BOX_EDGES {
                if let (Some(a), Some(b)) = (project(&corners[a]), project(&corners[b])) {
                    picture.line(a, b, colour);
                }
            }
        }
    }
    picture
}

/// The plan as an ASCII PLY: the cloud's points (grey, or their class's colour), and the
/// gripper bodies as coloured triangles (jaws: fingers and palm; cups: rim to stem end).
pub fn plan_ply(scene: &PlanScene<'_>) -> Vec<u8> {
    let mut vertices: Vec<(Vector3<f32>, Rgb)> = Vec::with_capacity(scene.cloud.len() + scene.classified.len());
    let mut faces: Vec<[usize; 3]> = Vec::new();
    let finite = |p: &Point| p.iter().all(|v| v.is_finite());
    vertices.extend(scene.cloud.iter().filter(|p| finite(p)).map(|p| (Vector3::from(*p), UNCLASSIFIED)));
    vertices.extend(scene.classified.iter().filter(|(p, _)| finite(p)).map(|(p, c)| (Vector3::from(*p), c.colour())));
    let (lo, hi) = score_range(scene.parallel.iter().map(|g| g.score));
    for g in scene.parallel {
        let colour = score_colour(g.score, lo, hi);
        for corners in jaw_parts(g, &scene.gripper) {
            let base = vertices.len();
            vertices.extend(corners.iter().map(|c| (*c, colour)));
            faces.extend(BOX_TRIANGLES.iter().map(|t| t.map(|i| base + i)));
        }
    }
    let (lo, hi) = score_range(scene.vacuum.iter().map(|g| g.score));
    for g in scene.vacuum {
        let colour = score_colour(g.score, lo, hi);
        let rings = cup_rings(g, &scene.gripper);
        let base = vertices.len();
        for ring in &rings {
            vertices.extend(ring.iter().map(|p| (*p, colour)));
        }
        for level in 0..rings.len() - 1 {
            for k in 0..RIM_SEGMENTS {
                let (a, b) = (base + level * RIM_SEGMENTS + k, base + level * RIM_SEGMENTS + (k + 1) % RIM_SEGMENTS);
                let (c, d) = (a + RIM_SEGMENTS, b + RIM_SEGMENTS);
                faces.push([a, b, d]);
                faces.push([a, d, c]);
            }
        }
    }
    let mut out = String::with_capacity(32 * vertices.len() + 16 * faces.len() + 256);
    let _ = write!(
        out,
        "ply\nformat ascii 1.0\ncomment multigrasp plan: cloud and grasps, camera frame, metres\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n\
         element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        vertices.len(),
        faces.len()
    );
    for (p, c) in &vertices {
        let _ = writeln!(out, "{} {} {} {} {} {}", p.x, p.y, p.z, c[0], c[1], c[2]);
    }
    for f in &faces {
        let _ = writeln!(out, "3 {} {} {}", f[0], f[1], f[2]);
    }
    out.into_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::ParallelGrasp;

    /// A 30 × 20 cm table at 0.6 m, 2 mm spacing, with a block of 4 cm at 0.55 m.
    fn table() -> Vec<Point> {
        let mut pts = Vec::new();
        for i in 0..150 {
            for j in 0..100 {
                let (x, y) = (-0.15 + i as f32 * 0.002, -0.1 + j as f32 * 0.002);
                let z = if x.abs() < 0.02 && y.abs() < 0.02 { 0.55 } else { 0.6 };
                pts.push([x, y, z]);
            }
        }
        pts
    }

    fn grasps() -> (ParallelGrasp, VacuumGrasp) {
        let jaw = ParallelGrasp {
            center: Point3::new(0.0, 0.0, 0.56),
            approach: Vector3::z(),
            angle: 0.0,
            width: 0.05,
            depth: 0.02,
            score: 0.9,
            object_id: Some(1),
        };
        let cup = VacuumGrasp { contact: Point3::new(0.1, 0.05, 0.6), normal: -Vector3::z(), score: 0.5, object_id: None };
        (jaw, cup)
    }

    #[test]
    fn a_picture_has_the_asked_size_and_draws_grasps_where_they_are() {
        let cloud = table();
        let (jaw, cup) = grasps();
        let classified: Vec<(Point, PointClass)> = cloud.iter().map(|p| (*p, PointClass::Support)).collect();
        let gripper = GripperGeometry::default();
        let scene = PlanScene { cloud: &cloud, classified: &classified, parallel: &[jaw], vacuum: &[cup], gripper };
        let camera = picture_camera(&cloud, None, 320).unwrap();
        assert_eq!(camera.width, 320);
        // The cloud spans 0.3 × 0.2 of its depth (at 0.6 m): height about 2/3 of the width.
        assert!((camera.height as f32 / 320.0 - 0.2 / 0.3).abs() < 0.1, "{}", camera.height);
        let picture = render(&scene, camera);
        assert_eq!(picture.pixels.len(), (camera.width * camera.height) as usize);
        let is_grasp = |c: Rgb| c[2] == 30 && c != BACKGROUND;
        // A pixel within 3 px of each finger's projected tip and of the cup's rim has a grasp colour.
        let near = |p: Vector3<f32>| {
            let (u, v) = camera.project(&Point3::from(p)).unwrap();
            let mut hit = false;
            for dy in -3i64..=3 {
                for dx in -3i64..=3 {
                    let (x, y) = (u.round() as i64 + dx, v.round() as i64 + dy);
                    hit |= x >= 0 && y >= 0 && picture.get(x as u32, y as u32).is_some_and(is_grasp);
                }
            }
            hit
        };
        for corners in jaw_parts(&jaw, &gripper) {
            assert!(near(corners[0]) && near(corners[7]));
        }
        assert!(near(cup.contact.coords + Vector3::new(0.01, 0.0, 0.0)));
        // Away from the grasps: the support's colour, no grasp colour and no background.
        let far = picture.get(5 + (0.04 * camera.fx) as u32, camera.height - 5 - (0.04 * camera.fy) as u32).unwrap();
        assert!(!is_grasp(far) && far != BACKGROUND, "{far:?}");
        // The best parallel grasp is green, the only cup green too (one score).
        assert_eq!(score_colour(0.9, 0.2, 0.9), [0, 200, 30]);
        assert_eq!(score_colour(0.2, 0.2, 0.9), [230, 0, 30]);
        let png = picture.to_png().unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }

    #[test]
    fn a_given_camera_is_scaled_to_the_picture() {
        let k = CameraIntrinsics::realsense_d435_1280x720();
        let half = picture_camera(&[], Some(k), 640).unwrap();
        let expected = CameraIntrinsics::realsense_d435_640x360();
        assert_eq!((half.width, half.height), (640, 360));
        assert!((half.fx - expected.fx).abs() < 1e-3 && (half.cx - expected.cx).abs() < 1e-3 && (half.cy - expected.cy).abs() < 1e-3);
        assert!(picture_camera(&[[0.0, 0.0, -1.0]], None, 100).is_none());
    }

    #[test]
    fn the_ply_holds_the_cloud_and_every_gripper_body() {
        let cloud = table();
        let (jaw, cup) = grasps();
        let scene = PlanScene { cloud: &cloud, classified: &[], parallel: &[jaw], vacuum: &[cup], gripper: GripperGeometry::default() };
        let text = String::from_utf8(plan_ply(&scene)).unwrap();
        let count = |key: &str| text.lines().find_map(|l| l.strip_prefix(key)).and_then(|n| n.trim().parse::<usize>().ok()).unwrap();
        let vertices = count("element vertex ");
        let faces = count("element face ");
        // 3 boxes of 8 corners and 12 triangles; 3 rings of 16 with 2 bands of 32 triangles.
        assert_eq!(vertices, cloud.len() + 24 + 48);
        assert_eq!(faces, 36 + 64);
        let body: Vec<&str> = text.lines().skip_while(|l| *l != "end_header").skip(1).collect();
        assert_eq!(body.len(), vertices + faces);
        assert!(body[vertices..].iter().all(|f| f.split(' ').skip(1).all(|i| i.parse::<usize>().unwrap() < vertices)));
    }
}
