//! Model-free collision check of the parallel gripper against the observed cloud, with the
//! semantics of GSNet's `ModelFreeCollisionDetector`: the scene is voxel-downsampled, each
//! grasp's fingers, palm ("bottom") and the approach corridor behind the palm ("shifting")
//! are boxes in the grasp frame, and a grasp collides when the points inside those boxes,
//! divided by the boxes' volume in voxels, exceed `collision_threshold` (0 by default: any
//! observed point inside the gripper rejects the grasp).

use multigrasp_geometry::Point;
use multigrasp_geometry::grasp::ParallelGrasp;
use multigrasp_geometry::gripper::JawGeometry;
use multigrasp_geometry::nalgebra::Vector3;
use multigrasp_geometry::neighbors::KdTree;
use serde::{Deserialize, Serialize};

/// Thresholds of the check; the gripper's dimensions are the shared `GripperGeometry`
/// (GSNet's finger sizes by default). The corridor length is GSNet's; the scene voxel
/// (5 mm) and the threshold (any point) are stricter than GSNet's 1 cm and 1 % of the
/// gripper volume, which were tuned on GraspNet-1Billion's noisy real clouds: with GSNet's
/// values 69 % of the default model's scored test_seen grasps hit something in the
/// simulated evaluator, whose physics collides on any surface point, and its parallel AP
/// was about two thirds of what it is with these.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CollisionConfig {
    /// Scene downsampling voxel, metres.
    pub voxel_size_m: f32,
    /// Length of the corridor behind the palm swept while approaching, metres.
    pub approach_distance_m: f32,
    /// Colliding share of the gripper volume (in voxels) above which a grasp is rejected.
    pub collision_threshold: f32,
    /// Which points the gripper is checked against.
    pub cloud: CollisionCloud,
}

/// The cloud of the collision check.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CollisionCloud {
    /// Every point of the frame (validated and cropped), as GSNet's detector reads the whole
    /// scene cloud. The default: on the simulated cell it doubled the model's parallel picks
    /// against `Sampled`.
    #[default]
    Input,
    /// Only the points the planner sampled (the model's 10 000): cheaper, but a finger that
    /// enters a part by a few millimetres often falls between them.
    Sampled,
}

impl Default for CollisionConfig {
    fn default() -> Self {
        CollisionConfig { voxel_size_m: 0.005, approach_distance_m: 0.05, collision_threshold: 0.0, cloud: CollisionCloud::Input }
    }
}

/// The downsampled scene, indexed once per frame and queried per grasp.
pub struct CollisionDetector {
    config: CollisionConfig,
    jaw: JawGeometry,
    points: Vec<Point>,
    tree: Option<KdTree>,
}

impl CollisionDetector {
    pub fn new(scene: &[Point], config: CollisionConfig, jaw: JawGeometry) -> Self {
        let points = voxel_downsample(scene, config.voxel_size_m);
        let tree = KdTree::new(&points).ok();
        CollisionDetector { config, jaw, points, tree }
    }

    /// Whether `g` collides with the scene.
    pub fn collides(&self, g: &ParallelGrasp) -> bool {
        let Some(tree) = &self.tree else {
            return false;
        };
        let c = &self.config;
        let body = GripperBody::new(g, c, &self.jaw);
        let r = g.rotation();
        let rt = r.matrix().transpose();
        // The query ball is centred on the body's extent along the approach (not on the grasp
        // centre, which sits near one end of it).
        let mid = g.center + r * Vector3::new(body.x_back + body.half_len, 0.0, 0.0);
        let mut inside = 0usize;
        let visited = tree.radius_visit(&[mid.x, mid.y, mid.z], body.radius(), |i, _| {
            let p = self.points[i as usize];
            if body.contains(&(rt * (Vector3::new(p[0], p[1], p[2]) - g.center.coords))) {
                inside += 1;
            }
        });
        if visited.is_err() {
            // A non-finite grasp cannot be checked: treat it as colliding.
            return true;
        }
        inside as f32 / (body.volume_voxels(c.voxel_size_m) + 1e-6) > c.collision_threshold
    }
}

/// The gripper's fingers, palm ("bottom") and approach corridor ("shifting") in the grasp
/// frame: x along the approach (the grasp centre at 0, fingertips at `depth`), y across
/// the jaws, z along the finger height.
struct GripperBody {
    depth: f32,
    half_w: f32,
    outer: f32,
    half_h: f32,
    finger_length: f32,
    palm_thickness: f32,
    /// Back of the approach corridor.
    x_back: f32,
    half_len: f32,
}

impl GripperBody {
    fn new(g: &ParallelGrasp, c: &CollisionConfig, jaw: &JawGeometry) -> Self {
        let half_w = g.width * 0.5;
        let x_back = g.depth - jaw.finger_length_m - jaw.palm_thickness_m - c.approach_distance_m;
        GripperBody {
            depth: g.depth,
            half_w,
            outer: half_w + jaw.finger_width_m,
            half_h: jaw.finger_height_m * 0.5,
            finger_length: jaw.finger_length_m,
            palm_thickness: jaw.palm_thickness_m,
            x_back,
            half_len: 0.5 * (g.depth - x_back),
        }
    }

    /// Radius of the ball about the body's middle that holds all of it.
    fn radius(&self) -> f32 {
        (self.half_len * self.half_len + self.outer * self.outer + self.half_h * self.half_h).sqrt()
    }

    /// Whether a grasp-frame point lies in the fingers, the palm or the corridor.
    fn contains(&self, l: &Vector3<f32>) -> bool {
        let (x, y, z) = (l.x, l.y, l.z);
        if z <= -self.half_h || z >= self.half_h || y <= -self.outer || y >= self.outer {
            return false;
        }
        let finger_x = x > self.depth - self.finger_length && x < self.depth;
        let in_finger = finger_x && (y < -self.half_w || y > self.half_w);
        let palm_x0 = self.depth - self.finger_length;
        let in_bottom = x <= palm_x0 && x > palm_x0 - self.palm_thickness;
        let in_shift = x <= palm_x0 - self.palm_thickness && x > self.x_back;
        in_finger || in_bottom || in_shift
    }

    /// The three boxes' volume in scene voxels.
    fn volume_voxels(&self, voxel_size_m: f32) -> f32 {
        let h = 2.0 * self.half_h;
        let finger_width = self.outer - self.half_w;
        let fingers = 2.0 * h * self.finger_length * finger_width;
        let across = 2.0 * h * self.outer;
        let bottom = across * self.palm_thickness;
        let shifting = across * (self.depth - self.finger_length - self.palm_thickness - self.x_back);
        (fingers + bottom + shifting) / voxel_size_m.powi(3)
    }
}

/// One point per occupied voxel (the first), as Open3D's voxel_down_sample keeps a
/// representative; coordinates are `floor(p / voxel)`. A whole frame (228 000 points) runs
/// through it per plan, hence the fast non-cryptographic hash.
fn voxel_downsample(points: &[Point], voxel: f32) -> Vec<Point> {
    let inv = 1.0 / voxel;
    let mut seen: rustc_hash::FxHashSet<(i32, i32, i32)> = rustc_hash::FxHashSet::default();
    seen.reserve(points.len() / 4);
    let mut out = Vec::new();
    for p in points {
        let key = ((p[0] * inv).floor() as i32, (p[1] * inv).floor() as i32, (p[2] * inv).floor() as i32);
        if seen.insert(key) {
            out.push(*p);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use multigrasp_geometry::nalgebra::{Point3, Vector3};

    /// A flat table at z = 0.6 (camera looking down +z), 1 mm grid over 20 × 20 cm.
    fn table() -> Vec<Point> {
        let mut pts = Vec::new();
        for i in 0..200 {
            for j in 0..200 {
                pts.push([-0.1 + i as f32 * 0.001, -0.1 + j as f32 * 0.001, 0.6]);
            }
        }
        pts
    }

    fn top_down(z: f32, depth: f32) -> ParallelGrasp {
        ParallelGrasp {
            center: Point3::new(0.0, 0.0, z),
            approach: Vector3::new(0.0, 0.0, 1.0),
            angle: 0.0,
            width: 0.04,
            depth,
            score: 1.0,
            object_id: None,
        }
    }

    #[test]
    fn fingers_pushed_into_the_table_collide() {
        let det = CollisionDetector::new(&table(), CollisionConfig::default(), JawGeometry::default());
        // Fingertips reach z = 0.58 + 0.04 = 0.62, 2 cm into the table.
        assert!(det.collides(&top_down(0.58, 0.04)));
    }

    #[test]
    fn a_grasp_above_the_table_is_free() {
        let det = CollisionDetector::new(&table(), CollisionConfig::default(), JawGeometry::default());
        // Fingertips at z = 0.5 + 0.02 = 0.52, 8 cm above the table.
        assert!(!det.collides(&top_down(0.5, 0.02)));
    }

    #[test]
    fn points_between_the_fingers_do_not_collide() {
        // A 10 cm-long, 2 cm-wide bar along x, between 4 cm-open fingers closing along y.
        let mut pts = Vec::new();
        for i in 0..100 {
            for j in 0..20 {
                pts.push([-0.0495 + i as f32 * 0.001, -0.0095 + j as f32 * 0.001, 0.52]);
            }
        }
        let det = CollisionDetector::new(&pts, CollisionConfig::default(), JawGeometry::default());
        let mut g = top_down(0.51, 0.02);
        g.angle = 0.0;
        // Closing axis must be along y for the bar to sit between the fingers.
        assert!(g.closing_axis().y.abs() > 0.99);
        assert!(!det.collides(&g));
        // Rotated by 90° the fingers land on the bar.
        g.angle = std::f32::consts::FRAC_PI_2;
        assert!(det.collides(&g));
    }

    #[test]
    fn the_query_ball_finds_every_point_in_the_gripper() {
        // Pseudo-random points in a 30 cm cube and grasps of every orientation, depth and
        // width; a brute-force scan of all points in the gripper's boxes decides.
        let mut state = 987654321u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        let points: Vec<Point> = (0..300).map(|_| [0.3 * next() - 0.15, 0.3 * next() - 0.15, 0.45 + 0.3 * next()]).collect();
        let config = CollisionConfig { voxel_size_m: 1e-4, ..CollisionConfig::default() };
        let det = CollisionDetector::new(&points, config, JawGeometry::default());
        assert_eq!(det.points.len(), points.len());
        let (mut hits, mut misses) = (0, 0);
        for _ in 0..1_000 {
            let approach = Vector3::new(next() - 0.5, next() - 0.5, next() - 0.5);
            let g = ParallelGrasp {
                center: Point3::new(0.2 * next() - 0.1, 0.2 * next() - 0.1, 0.5 + 0.2 * next()),
                approach: approach.normalize(),
                angle: std::f32::consts::PI * next(),
                width: 0.1 * next(),
                depth: 0.01 + 0.03 * next(),
                score: 1.0,
                object_id: None,
            };
            let body = GripperBody::new(&g, &config, &JawGeometry::default());
            let rt = g.rotation().matrix().transpose();
            let brute = points.iter().any(|p| body.contains(&(rt * (Vector3::new(p[0], p[1], p[2]) - g.center.coords))));
            assert_eq!(det.collides(&g), brute, "{g:?}");
            if brute { hits += 1 } else { misses += 1 }
        }
        // Both outcomes occur, so the comparison means something.
        assert!(hits > 100 && misses > 100, "{hits} colliding, {misses} free");
    }

    #[test]
    fn empty_scene_never_collides() {
        let det = CollisionDetector::new(&[], CollisionConfig::default(), JawGeometry::default());
        assert!(!det.collides(&top_down(0.5, 0.02)));
    }
}
