//! Values exchanged with a robot controller. Poses are `Isometry3<f64>` in the robot base
//! frame; the TCP frame's x axis is the approach direction (the planner's grasp convention).
use std::time::Duration;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Six joint angles, rad, base to wrist.
pub type JointVector = [f64; 6];

/// The two end-effectors of the cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ToolId {
    Parallel,
    Vacuum,
}

impl ToolId {
    pub const ALL: [ToolId; 2] = [ToolId::Parallel, ToolId::Vacuum];
    pub fn name(self) -> &'static str {
        match self {
            ToolId::Parallel => "parallel",
            ToolId::Vacuum => "vacuum",
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum SafetyState {
    Normal,
    /// Motion is refused until `reset_protective_stop`.
    ProtectiveStop {
        reason: String,
    },
}

/// What an industrial tool changer's sensors report.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ToolChangerStatus {
    /// The coupler's locking mechanism is engaged.
    pub locked: bool,
    /// A tool plate sits against the coupler.
    pub tool_present: bool,
    /// The coupler is at a station's docking pose.
    pub in_stand: bool,
    /// Tool on the coupler (present, locked or not).
    pub tool_id: Option<ToolId>,
    /// Station the coupler is docked at.
    pub station: Option<u32>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct RobotState {
    pub joints: JointVector,
    /// TCP of the mounted tool (the coupler face when none).
    pub tcp: Isometry3<f64>,
    /// Tool locked on the coupler.
    pub tool: Option<ToolId>,
    pub safety: SafetyState,
    pub tool_changer: ToolChangerStatus,
    /// Controller clock since power-on (simulated time for the simulated arm).
    pub controller_time: Duration,
}

/// A move's destination: joint angles, or a TCP pose the controller solves IK for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MoveTarget {
    Joints(JointVector),
    Pose(Isometry3<f64>),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum MotionKind {
    Joint,
    Linear,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PathSegment {
    pub kind: MotionKind,
    pub pose: Isometry3<f64>,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GripperStatus {
    /// Finger opening, m.
    pub width: f64,
    /// Force applied, N (0 when open).
    pub force: f64,
    /// The fingers stopped on an object before closing fully.
    pub object_detected: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct VacuumStatus {
    pub on: bool,
    /// Gauge pressure at the cup, kPa (negative = vacuum).
    pub pressure_kpa: f64,
    /// The vacuum switch reports a held part.
    pub part_present: bool,
}

/// One depth frame of the cell camera.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraFrame {
    /// Camera-frame points, metres (valid pixels only).
    pub points: Vec<[f32; 3]>,
    /// Camera optical frame → robot base frame (hand-eye calibration).
    pub camera_to_base: Isometry3<f64>,
    pub controller_time: Duration,
}

/// A tool stand of the changer: where the coupler docks to leave or take its tool.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ToolStation {
    pub id: u32,
    /// The tool this stand is made for.
    pub tool: ToolId,
    /// Coupler pose (the TCP with no tool) when docked, base frame.
    pub dock: Isometry3<f64>,
    /// The coupler enters and leaves the stand along base z over this distance, m.
    pub approach_distance: f64,
}

impl ToolStation {
    /// The pose above the dock from which the coupler moves straight in.
    pub fn approach(&self) -> Isometry3<f64> {
        Translation3::from(Vector3::z() * self.approach_distance) * self.dock
    }
}

/// Coupler → TCP transforms of the cell's tools (what an integrator enters as TCP offsets).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ToolOffsets {
    /// Length from the coupler face to the parallel gripper's fingertip midpoint, m.
    pub parallel_length: f64,
    /// Length from the coupler face to the vacuum cup's lip, m.
    pub vacuum_length: f64,
}

impl Default for ToolOffsets {
    fn default() -> Self {
        ToolOffsets { parallel_length: 0.16, vacuum_length: 0.14 }
    }
}

impl ToolOffsets {
    /// Coupler frame → TCP frame of `tool`. The TCP shares the coupler's orientation (x axis
    /// = approach); tools extend along the approach.
    pub fn coupler_to_tcp(&self, tool: Option<ToolId>) -> Isometry3<f64> {
        let length = match tool {
            None => 0.0,
            Some(ToolId::Parallel) => self.parallel_length,
            Some(ToolId::Vacuum) => self.vacuum_length,
        };
        Isometry3::from_parts(Translation3::new(length, 0.0, 0.0), UnitQuaternion::identity())
    }
}
