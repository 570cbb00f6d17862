//! The robot-cell side of multigrasp: what PLCs, robot controllers and orchestration
//! systems link against. Free of the model's dependencies.

pub mod arm_server;
pub mod cell;
#[doc(hidden)]
pub mod fuzz_targets;
pub mod loadgen;
pub mod planner;
pub mod robot;
pub mod sim_arm;
