//! A deterministic synthetic table-top frame for benchmarks, examples and `model info`:
//! a table plane with a few boxes and cylinders, in the camera frame (z forward, metres).
//! At 20 000 points it occupies about 6 000–7 000 voxels of 5 mm, like the reference
//! scene (6 432 voxels).

use multigrasp_geometry::Point;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Camera-to-table distance, metres.
pub const TABLE_DEPTH_M: f32 = 0.6;
/// Half extent of the visible table, metres (x, y).
pub const TABLE_HALF_EXTENT_M: [f32; 2] = [0.2, 0.15];

/// `n` points of the synthetic scene from `seed`.
pub fn table_top_scene(n: usize, seed: u64) -> Vec<Point> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // (centre x, centre y, half size x, half size y, height) of the boxes, metres.
    let boxes = [(0.05f32, 0.02f32, 0.03f32, 0.04f32, 0.06f32), (-0.09, -0.05, 0.04, 0.025, 0.04), (0.1, -0.08, 0.02, 0.02, 0.08)];
    // (centre x, centre y, radius, height) of the cylinders.
    let cylinders = [(-0.06f32, 0.07f32, 0.03f32, 0.1f32)];
    let [hx, hy] = TABLE_HALF_EXTENT_M;
    (0..n)
        .map(|i| match i % 5 {
            0 | 1 => [rng.random_range(-hx..hx), rng.random_range(-hy..hy), TABLE_DEPTH_M],
            2 | 3 => {
                let (cx, cy, sx, sy, h) = boxes[rng.random_range(0..boxes.len())];
                // Top face and the two faces seen by the camera.
                match rng.random_range(0..3) {
                    0 => [cx + rng.random_range(-sx..sx), cy + rng.random_range(-sy..sy), TABLE_DEPTH_M - h],
                    1 => [cx - sx, cy + rng.random_range(-sy..sy), TABLE_DEPTH_M - rng.random_range(0.0..h)],
                    _ => [cx + rng.random_range(-sx..sx), cy - sy, TABLE_DEPTH_M - rng.random_range(0.0..h)],
                }
            }
            _ => {
                let (cx, cy, r, h) = cylinders[0];
                let a: f32 = rng.random_range(std::f32::consts::PI..2.0 * std::f32::consts::PI);
                [cx + r * a.cos(), cy + r * a.sin(), TABLE_DEPTH_M - rng.random_range(0.0..h)]
            }
        })
        .collect()
}
