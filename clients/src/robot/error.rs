//! Typed errors of a robot controller, as integrators expect them from a real one.
use std::time::Duration;

/// A safety rule of the tool changer and grippers that refused a command.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Interlock {
    /// Unlocking the coupler is allowed only while the mounted tool sits in its own stand.
    UnlockOutsideStand,
    /// The vacuum generator runs only with the vacuum tool locked on.
    VacuumWithoutVacuumTool,
    /// Finger commands need the parallel gripper locked on.
    GripperWithoutParallelTool,
    /// The arm may not move with a tool on an unlocked coupler away from a stand.
    MotionUnlockedInMidAir,
    /// A mounted tool may not be driven into a stand that already holds a tool.
    StandOccupied,
}

impl Interlock {
    pub fn name(self) -> &'static str {
        match self {
            Interlock::UnlockOutsideStand => "unlock_outside_stand",
            Interlock::VacuumWithoutVacuumTool => "vacuum_without_vacuum_tool",
            Interlock::GripperWithoutParallelTool => "gripper_without_parallel_tool",
            Interlock::MotionUnlockedInMidAir => "motion_unlocked_in_mid_air",
            Interlock::StandOccupied => "stand_occupied",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        [
            Interlock::UnlockOutsideStand,
            Interlock::VacuumWithoutVacuumTool,
            Interlock::GripperWithoutParallelTool,
            Interlock::MotionUnlockedInMidAir,
            Interlock::StandOccupied,
        ]
        .into_iter()
        .find(|i| i.name() == name)
    }
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum RobotError {
    #[error("interlock {}: {detail}", .rule.name())]
    Interlock { rule: Interlock, detail: String },
    /// The controller cannot execute commands now (protective stop, tool not verified, ...).
    #[error("not ready: {reason}")]
    NotReady { reason: String },
    /// No joint solution reaches the target, or it lies outside the joint limits.
    #[error("unreachable: {reason}")]
    Unreachable { reason: String },
    #[error("invalid argument {field}: {reason}")]
    InvalidArgument { field: String, reason: String },
    #[error("{operation} timed out after {after:?}")]
    Timeout { operation: String, after: Duration },
    /// The link to the controller failed (network, protocol).
    #[error("controller communication failed: {reason}")]
    Comms { reason: String },
}

impl RobotError {
    pub fn interlock(rule: Interlock, detail: impl Into<String>) -> Self {
        RobotError::Interlock { rule, detail: detail.into() }
    }
    pub fn not_ready(reason: impl Into<String>) -> Self {
        RobotError::NotReady { reason: reason.into() }
    }
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        RobotError::InvalidArgument { field: field.into(), reason: reason.into() }
    }
}
