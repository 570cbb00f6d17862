//! Model-free collision check of the parallel gripper against the observed cloud, with the
//! semantics of GSNet's `ModelFreeCollisionDetector`: the scene is voxel-downsampled, each
//! grasp's fingers, palm ("bottom") and the approach corridor behind the palm ("shifting")
//! are boxes in the grasp frame, and a grasp collides when the points inside those boxes,
//! divided by the boxes' volume in voxels, exceed `collision_threshold` (0 by default: any
//! observed point inside the gripper rejects the grasp).

use std::collections::HashMap;

use multigrasp_geometry::Point;
use multigrasp_geometry::grasp::{PARALLEL_GRASP_HEIGHT, ParallelGrasp};
use multigrasp_geometry::neighbors::KdTree;
use serde::{Deserialize, Serialize};

/// Gripper geometry and thresholds. Finger and corridor sizes are GSNet's; the scene voxel
/// (5 mm) and the threshold (any point) are stricter than GSNet's 1 cm and 1 % of the
/// gripper volume, which were tuned on GraspNet-1Billion's noisy real clouds: with GSNet's
/// values 69 % of the default model's scored test_seen grasps hit something in the
/// simulated evaluator, whose physics collides on any surface point, and its parallel AP
/// is 9.4 / 14.2 / 6.4 against 15.2 / 20.3 / 8.2 with these (RESULTS.md).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CollisionConfig {
    /// Scene downsampling voxel, metres.
    pub voxel_size_m: f32,
    pub finger_width_m: f32,
    pub finger_length_m: f32,
    /// Length of the corridor behind the palm swept while approaching, metres.
    pub approach_distance_m: f32,
    /// Colliding share of the gripper volume (in voxels) above which a grasp is rejected.
    pub collision_threshold: f32,
}

impl Default for CollisionConfig {
    fn default() -> Self {
        CollisionConfig {
            voxel_size_m: 0.005,
            finger_width_m: 0.01,
            finger_length_m: 0.06,
            approach_distance_m: 0.05,
            collision_threshold: 0.0,
        }
    }
}

/// The downsampled scene, indexed once per frame and queried per grasp.
pub struct CollisionDetector {
    config: CollisionConfig,
    points: Vec<Point>,
    tree: Option<KdTree>,
}

impl CollisionDetector {
    pub fn new(scene: &[Point], config: CollisionConfig) -> Self {
        let points = voxel_downsample(scene, config.voxel_size_m);
        let tree = KdTree::new(&points).ok();
        CollisionDetector { config, points, tree }
    }

    /// Whether `g` collides with the scene.
    pub fn collides(&self, g: &ParallelGrasp) -> bool {
        let Some(tree) = &self.tree else {
            return false;
        };
        let c = &self.config;
        let half_h = PARALLEL_GRASP_HEIGHT * 0.5;
        let half_w = g.width * 0.5;
        let outer = half_w + c.finger_width_m;
        // Local x ranges from the back of the approach corridor to the fingertips.
        let x_back = g.depth - c.finger_length_m - c.finger_width_m - c.approach_distance_m;
        let reach = g.depth.abs().max(x_back.abs());
        let radius = (reach * reach + outer * outer + half_h * half_h).sqrt();
        let r = g.rotation();
        let rt = r.matrix().transpose();
        let center = [g.center.x, g.center.y, g.center.z];
        let mut inside = 0usize;
        let visited = tree.radius_visit(&center, radius, |i, _| {
            let p = self.points[i as usize];
            let d = multigrasp_geometry::nalgebra::Vector3::new(
                p[0] - center[0],
                p[1] - center[1],
                p[2] - center[2],
            );
            let l = rt * d;
            let (x, y, z) = (l.x, l.y, l.z);
            if z <= -half_h || z >= half_h || y <= -outer || y >= outer {
                return;
            }
            let finger_x = x > g.depth - c.finger_length_m && x < g.depth;
            let in_finger = finger_x && (y < -half_w || y > half_w);
            let palm_x0 = g.depth - c.finger_length_m;
            let in_bottom = x <= palm_x0 && x > palm_x0 - c.finger_width_m;
            let in_shift = x <= palm_x0 - c.finger_width_m && x > x_back;
            if in_finger || in_bottom || in_shift {
                inside += 1;
            }
        });
        if visited.is_err() {
            // A non-finite grasp cannot be checked: treat it as colliding.
            return true;
        }
        let v3 = c.voxel_size_m.powi(3);
        let h = PARALLEL_GRASP_HEIGHT;
        let fingers = 2.0 * h * c.finger_length_m * c.finger_width_m;
        let bottom = h * (g.width + 2.0 * c.finger_width_m) * c.finger_width_m;
        let shifting = h * (g.width + 2.0 * c.finger_width_m) * c.approach_distance_m;
        let volume = (fingers + bottom + shifting) / v3;
        inside as f32 / (volume + 1e-6) > c.collision_threshold
    }
}

/// One point per occupied voxel (the first), as Open3D's voxel_down_sample keeps a
/// representative; coordinates are `floor(p / voxel)`.
fn voxel_downsample(points: &[Point], voxel: f32) -> Vec<Point> {
    let inv = 1.0 / voxel;
    let mut seen: HashMap<(i32, i32, i32), ()> = HashMap::with_capacity(points.len() / 4);
    let mut out = Vec::new();
    for p in points {
        let key = (
            (p[0] * inv).floor() as i32,
            (p[1] * inv).floor() as i32,
            (p[2] * inv).floor() as i32,
        );
        if seen.insert(key, ()).is_none() {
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
        let det = CollisionDetector::new(&table(), CollisionConfig::default());
        // Fingertips reach z = 0.58 + 0.04 = 0.62, 2 cm into the table.
        assert!(det.collides(&top_down(0.58, 0.04)));
    }

    #[test]
    fn a_grasp_above_the_table_is_free() {
        let det = CollisionDetector::new(&table(), CollisionConfig::default());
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
        let det = CollisionDetector::new(&pts, CollisionConfig::default());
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
    fn empty_scene_never_collides() {
        let det = CollisionDetector::new(&[], CollisionConfig::default());
        assert!(!det.collides(&top_down(0.5, 0.02)));
    }
}
