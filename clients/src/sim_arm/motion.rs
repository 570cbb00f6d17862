//! Motion-time model of the simulated arm: trapezoidal velocity profiles per joint (joint
//! moves) or along the TCP path (linear moves), as robot controllers plan them.
use std::time::Duration;

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use crate::robot::JointVector;

/// Speeds and accelerations of the motion model. Defaults are URScript's `movej`
/// (a = 1.4 rad/s², v = 1.05 rad/s) and `movel` (a = 1.2 m/s², v = 0.25 m/s) defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MotionConfig {
    /// Joint speed, rad/s, and acceleration, rad/s², of joint moves.
    pub joint_speed: f64,
    pub joint_acceleration: f64,
    /// TCP speed, m/s, and acceleration, m/s², of linear moves.
    pub linear_speed: f64,
    pub linear_acceleration: f64,
    /// TCP rotation speed, rad/s, and acceleration, rad/s², of linear moves.
    pub rotation_speed: f64,
    pub rotation_acceleration: f64,
    /// Settling time added at the end of every move, s (the controller's in-position wait).
    pub settle_time: f64,
}

impl Default for MotionConfig {
    fn default() -> Self {
        MotionConfig {
            joint_speed: 1.05,
            joint_acceleration: 1.4,
            linear_speed: 0.25,
            linear_acceleration: 1.2,
            rotation_speed: 1.05,
            rotation_acceleration: 1.4,
            settle_time: 0.05,
        }
    }
}

/// Time of a rest-to-rest move over `distance` with peak speed `v` and acceleration `a`
/// (triangular profile when the distance is too short to reach `v`).
pub fn trapezoid_time(distance: f64, v: f64, a: f64) -> f64 {
    let d = distance.abs();
    if d == 0.0 {
        return 0.0;
    }
    let ramp = v * v / a;
    if d >= ramp { d / v + v / a } else { 2.0 * (d / a).sqrt() }
}

impl MotionConfig {
    /// Joint move: the slowest joint sets the time (all joints arrive together).
    pub fn joint_move(&self, from: &JointVector, to: &JointVector) -> Duration {
        let t = from.iter().zip(to).map(|(a, b)| trapezoid_time(b - a, self.joint_speed, self.joint_acceleration)).fold(0.0, f64::max);
        Duration::from_secs_f64(t + self.settle_time)
    }

    /// Linear move: translation and rotation profiles, the slower one sets the time.
    pub fn linear_move(&self, from: &Isometry3<f64>, to: &Isometry3<f64>) -> Duration {
        let dist = (to.translation.vector - from.translation.vector).norm();
        let angle = from.rotation.angle_to(&to.rotation);
        let t = trapezoid_time(dist, self.linear_speed, self.linear_acceleration).max(trapezoid_time(
            angle,
            self.rotation_speed,
            self.rotation_acceleration,
        ));
        Duration::from_secs_f64(t + self.settle_time)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trapezoid_and_triangle_profiles() {
        // v = 1, a = 1: ramp distance 1. Distance 3 → 3/1 + 1/1 = 4 s.
        assert!((trapezoid_time(3.0, 1.0, 1.0) - 4.0).abs() < 1e-12);
        // Distance 0.25 < ramp → triangle: 2·√(0.25/1) = 1 s.
        assert!((trapezoid_time(0.25, 1.0, 1.0) - 1.0).abs() < 1e-12);
        // Continuous at the ramp distance: both formulas give 2 s.
        assert!((trapezoid_time(1.0, 1.0, 1.0) - 2.0).abs() < 1e-12);
        assert_eq!(trapezoid_time(0.0, 1.0, 1.0), 0.0);
        let m = MotionConfig { settle_time: 0.0, ..MotionConfig::default() };
        // Joint move 1.05 rad on one joint at v 1.05, a 1.4: ramp 0.7875 < 1.05 → 1 + 0.75 s.
        let t = m.joint_move(&[0.0; 6], &[0.0, 1.05, 0.0, 0.0, 0.0, 0.0]);
        assert!((t.as_secs_f64() - 1.75).abs() < 1e-9, "{t:?}");
        // Linear 0.5 m at v 0.25, a 1.2: 2 + 0.2083 s.
        let l = m.linear_move(&Isometry3::identity(), &Isometry3::translation(0.3, 0.4, 0.0));
        assert!((l.as_secs_f64() - (2.0 + 0.25 / 1.2)).abs() < 1e-9, "{l:?}");
    }
}
