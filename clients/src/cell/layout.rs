//! The physical layout of the cell, in the robot base frame: tool stands, drop bin, home
//! pose, camera and the table workspace. Both the integrator's runner and the simulated
//! world read it, as both a real cell's program and its hardware follow one drawing.
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::robot::{JointVector, ToolId, ToolOffsets, ToolStation};

/// Axis-aligned box, base frame, metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BaseBox {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl BaseBox {
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }
}

/// The parallel gripper's jaws as a box in its TCP frame (fingertip midpoint; x = approach,
/// y = closing): from the fingertips back to the palm's rear face, across both fingers at
/// the commanded opening, and the jaws' height. The runner keeps this box off the table.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParallelJaws {
    /// Fingertips to the palm's rear face, m.
    pub length: f64,
    /// Thickness of one finger along the closing axis, m.
    pub finger_width: f64,
    /// Extent across the closing plane, m.
    pub height: f64,
}

impl Default for ParallelJaws {
    /// The simulated arm's gripper (`SimArmConfig`: 4 cm past the grasp centre, 2 cm palm
    /// depth, 1 cm fingers, 2 cm high).
    fn default() -> Self {
        ParallelJaws { length: 0.07, finger_width: 0.01, height: 0.02 }
    }
}

impl ParallelJaws {
    /// Lowest base-frame z of the jaws at `tcp` with the fingers `opening` apart.
    pub fn lowest_z(&self, tcp: &Isometry3<f64>, opening: f64) -> f64 {
        let half = opening / 2.0 + self.finger_width;
        let mut low = f64::INFINITY;
        for x in [-self.length, 0.0] {
            for y in [-half, half] {
                for z in [-self.height / 2.0, self.height / 2.0] {
                    low = low.min((tcp * Point3::new(x, y, z)).z);
                }
            }
        }
        low
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellLayout {
    /// Robot base in the world (table) frame; the table top is world z = 0, centred at the origin.
    pub base_in_world: Isometry3<f64>,
    pub home_joints: JointVector,
    pub stations: Vec<ToolStation>,
    pub tool_offsets: ToolOffsets,
    /// TCP pose (any tool) at which a held object is released over the bin.
    pub bin_drop: Isometry3<f64>,
    /// A released object lands in the bin when the TCP is inside this box.
    pub bin_region: BaseBox,
    /// Camera eye and look-at point, world frame, m.
    pub camera_eye_world: [f64; 3],
    pub camera_target_world: [f64; 3],
    /// Azimuth of the image's "up" direction on the table, rad (`multigrasp_sim::camera::look_at`).
    pub camera_up_azimuth: f64,
    /// Points outside this box are not sent to the planner (the table and what lies on it).
    pub workspace: BaseBox,
    /// Pre-grasp stand-off along the approach, m.
    pub pregrasp_distance: f64,
    /// Lift after closing, along base z, m.
    pub lift_height: f64,
    pub parallel_jaws: ParallelJaws,
}

/// Coupler pointing straight down: its x axis (approach) along −z of the base.
pub fn pointing_down() -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2)
}

impl Default for CellLayout {
    fn default() -> Self {
        use std::f64::consts::FRAC_PI_2;
        let down = pointing_down();
        let at = |x, y, z| Isometry3::from_parts(Translation3::new(x, y, z), down);
        CellLayout {
            // The base stands 0.55 m from the table centre, so the whole drop area is within
            // the UR5e's 0.85 m reach with the tool pointing down.
            base_in_world: Isometry3::translation(-0.55, 0.0, 0.0),
            home_joints: [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0],
            // Stands on the table: the coupler docks 0.22 m up so the longest tool (0.16 m)
            // hangs clear of the table top.
            stations: vec![
                ToolStation { id: 1, tool: ToolId::Parallel, dock: at(0.25, 0.40, 0.22), approach_distance: 0.10 },
                ToolStation { id: 2, tool: ToolId::Vacuum, dock: at(0.25, -0.40, 0.22), approach_distance: 0.10 },
            ],
            tool_offsets: ToolOffsets::default(),
            bin_drop: at(0.05, 0.50, 0.30),
            bin_region: BaseBox { min: [-0.10, 0.35, 0.0], max: [0.20, 0.65, 1.0] },
            camera_eye_world: [0.05, 0.0, 0.70],
            camera_target_world: [0.0, 0.0, 0.0],
            // Image up points away from the robot base (−x of the world is the base side).
            camera_up_azimuth: std::f64::consts::PI,
            workspace: BaseBox { min: [0.25, -0.30, -0.03], max: [0.85, 0.30, 0.35] },
            pregrasp_distance: 0.08,
            lift_height: 0.15,
            parallel_jaws: ParallelJaws::default(),
        }
    }
}

impl CellLayout {
    /// Height of the table top in the base frame (world z = 0), m.
    pub fn table_top_z(&self) -> f64 {
        (self.base_in_world.inverse() * Point3::origin()).z
    }

    pub fn station_for(&self, tool: ToolId) -> Option<&ToolStation> {
        self.stations.iter().find(|s| s.tool == tool)
    }
}
