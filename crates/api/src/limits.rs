//! What a request may carry: sizes and ranges checked before any work is queued.

use serde::{Deserialize, Serialize};

/// Input limits, enforced before any work is queued.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct Limits {
    /// Largest cloud accepted, points. 1280×720 = 921 600 fits.
    pub max_points: u32,
    /// gRPC decode limit, bytes. tonic's default is 4 MiB; a 1280×720 xyz f32 cloud is
    /// 11.06 MB, so the default here is 16 MiB.
    pub max_message_bytes: usize,
    /// Largest depth image accepted, pixels.
    pub max_depth_pixels: u64,
    /// Fewest finite points (after cropping) a frame must keep to be planned.
    pub min_points: u32,
    /// Longest frame_id accepted, bytes.
    pub max_frame_id_bytes: usize,
    /// Default and largest `max_grasps_per_gripper`.
    pub default_max_grasps: u32,
    pub max_grasps: u32,
    /// Largest |coordinate| of a point, metres, camera frame: a corrupt frame (a flipped
    /// exponent bit) is refused by name instead of failing inside a planner. The network's
    /// voxel grid holds ±32 767 voxels (±163 m at its 5 mm voxel).
    pub max_coordinate_m: f32,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_points: 1_048_576,
            max_message_bytes: 16 * 1024 * 1024,
            max_depth_pixels: 1_048_576,
            min_points: 64,
            max_frame_id_bytes: 128,
            default_max_grasps: 20,
            max_grasps: 1024,
            max_coordinate_m: 100.0,
        }
    }
}
