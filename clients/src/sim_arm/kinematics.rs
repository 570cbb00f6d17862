//! Forward and inverse kinematics of the simulated arm: a UR5e (Universal Robots' published
//! standard DH parameters), IK by damped least squares on a numerical Jacobian.
use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

use crate::robot::JointVector;

/// UR5e standard DH parameters: d, a (m), alpha (rad) per joint.
pub const UR5E_D: [f64; 6] = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996];
pub const UR5E_A: [f64; 6] = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0];
pub const UR5E_ALPHA: [f64; 6] = [std::f64::consts::FRAC_PI_2, 0.0, 0.0, std::f64::consts::FRAC_PI_2, -std::f64::consts::FRAC_PI_2, 0.0];
/// UR5e joint range: ±360° on every joint.
pub const JOINT_LIMIT_RAD: f64 = 2.0 * std::f64::consts::PI;

/// Settings of the IK solver.
#[derive(Clone, Debug)]
pub struct IkConfig {
    pub max_iterations: usize,
    /// Converged below these errors, m and rad.
    pub position_tolerance: f64,
    pub rotation_tolerance: f64,
    /// Damping of the least-squares step (keeps steps finite near singularities).
    pub damping: f64,
    /// Largest joint change per iteration, rad.
    pub max_step: f64,
    /// Finite-difference step of the Jacobian, rad.
    pub jacobian_step: f64,
}

impl Default for IkConfig {
    fn default() -> Self {
        IkConfig {
            max_iterations: 300,
            position_tolerance: 1e-5,
            rotation_tolerance: 1e-4,
            damping: 0.01,
            max_step: 0.3,
            jacobian_step: 1e-6,
        }
    }
}

fn dh(theta: f64, d: f64, a: f64, alpha: f64) -> Isometry3<f64> {
    // Rz(theta) · Tz(d) · Tx(a) · Rx(alpha)
    Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.0), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta))
        * Isometry3::from_parts(Translation3::new(a, 0.0, d), UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha))
}

/// Flange pose in the base frame.
pub fn forward(q: &JointVector) -> Isometry3<f64> {
    (0..6).fold(Isometry3::identity(), |t, i| t * dh(q[i], UR5E_D[i], UR5E_A[i], UR5E_ALPHA[i]))
}

/// Pose error (position; rotation vector), base frame, from `from` to `to`.
fn pose_error(from: &Isometry3<f64>, to: &Isometry3<f64>) -> Vector6<f64> {
    let dp = to.translation.vector - from.translation.vector;
    let dr = (to.rotation * from.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

/// Joint angles reaching `target` (flange, base frame), starting from `seed`; `None` when the
/// solver does not converge or the solution leaves the joint limits.
pub fn inverse(target: &Isometry3<f64>, seed: &JointVector, cfg: &IkConfig) -> Option<JointVector> {
    let mut q = *seed;
    for _ in 0..cfg.max_iterations {
        let current = forward(&q);
        let e = pose_error(&current, target);
        if e.fixed_rows::<3>(0).norm() < cfg.position_tolerance && e.fixed_rows::<3>(3).norm() < cfg.rotation_tolerance {
            return Some(nearest_turns(&q, seed));
        }
        let mut j = Matrix6::zeros();
        for i in 0..6 {
            let mut qi = q;
            qi[i] += cfg.jacobian_step;
            j.set_column(i, &(pose_error(&current, &forward(&qi)) / cfg.jacobian_step));
        }
        let jjt = j * j.transpose() + Matrix6::identity() * cfg.damping * cfg.damping;
        let dq = j.transpose() * jjt.lu().solve(&e)?;
        let scale = (cfg.max_step / dq.amax()).min(1.0);
        for i in 0..6 {
            q[i] += dq[i] * scale;
        }
    }
    None
}

/// The same joint angles shifted by whole turns to lie nearest to `reference` within the
/// joint limits (a revolute joint reaches the same pose every 2π).
pub fn nearest_turns(q: &JointVector, reference: &JointVector) -> JointVector {
    let tau = std::f64::consts::TAU;
    let mut out = *q;
    for i in 0..6 {
        let mut v = q[i] + tau * ((reference[i] - q[i]) / tau).round();
        while v > JOINT_LIMIT_RAD {
            v -= tau;
        }
        while v < -JOINT_LIMIT_RAD {
            v += tau;
        }
        out[i] = v;
    }
    out
}

/// Tries `seeds` in order; the first converged solution wins. Seeds the base joint towards
/// the target's azimuth too, where the damped solver converges from far poses.
pub fn inverse_from(target: &Isometry3<f64>, seeds: &[JointVector], cfg: &IkConfig) -> Option<JointVector> {
    let mut all: Vec<JointVector> = seeds.to_vec();
    if let Some(last) = seeds.last() {
        let here = forward(last).translation.vector;
        let there = target.translation.vector;
        let mut turned = *last;
        turned[0] += there.y.atan2(there.x) - here.y.atan2(here.x);
        all.push(turned);
    }
    all.iter().find_map(|seed| inverse(target, seed, cfg).map(|q| nearest_turns(&q, &seeds[0])))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn zero_configuration_matches_the_published_ur5e_pose() {
        // All joints at 0: the arm lies straight along −x; flange at (a2 + a3, −(d4 + d6), d1 − d5).
        let t = forward(&[0.0; 6]);
        let p = t.translation.vector;
        assert!((p - Vector3::new(-0.8172, -0.2329, 0.0628)).norm() < 1e-9, "{p}");
        // Hand-computed: shoulder lift −90° turns the arm (−x at zero) upright about y, so the
        // flange rises to d1 + |a2 + a3| and the wrist's −d5 offset (−z at zero) turns to −x.
        let up = forward(&[0.0, -FRAC_PI_2, 0.0, 0.0, 0.0, 0.0]).translation.vector;
        assert!((up - Vector3::new(-0.0997, -0.2329, 0.1625 + 0.8172)).norm() < 1e-9, "{up}");
    }

    #[test]
    fn inverse_reaches_poses_forward_produces() {
        let seed = [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0];
        for q in [[0.3, -1.2, 1.4, -1.8, -1.5, 0.4], [-0.4, -1.9, 1.9, -1.5, -1.6, -0.7]] {
            let target = forward(&q);
            let sol = inverse(&target, &seed, &IkConfig::default()).expect("converges");
            let e = pose_error(&forward(&sol), &target);
            assert!(e.norm() < 1e-4, "{e}");
        }
        // From the other side of the base only the azimuth-turned seed converges reliably.
        let behind = forward(&[3.0, -1.2, 1.4, -1.8, -1.5, 0.4]);
        let sol = inverse_from(&behind, &[seed], &IkConfig::default()).expect("converges");
        assert!(pose_error(&forward(&sol), &behind).norm() < 1e-4);
        assert!(sol.iter().all(|v| v.abs() <= JOINT_LIMIT_RAD));
        let wrapped = nearest_turns(&[7.0, 0.0, 0.0, 0.0, 0.0, -7.0], &[0.0; 6]);
        assert!((wrapped[0] - (7.0 - std::f64::consts::TAU)).abs() < 1e-12 && (wrapped[5] + 7.0 - std::f64::consts::TAU).abs() < 1e-12);
        // Out of reach (2 m away).
        let far = Isometry3::translation(2.0, 0.0, 0.3);
        assert!(inverse(&far, &seed, &IkConfig::default()).is_none());
    }
}
