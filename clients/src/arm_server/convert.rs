//! Robot types ⇄ `multigrasp.v1` robot messages, and typed errors ⇄ gRPC status.
use std::time::Duration;

use multigrasp_api::v1 as pb;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use tonic::{Code, Status};

use crate::robot::*;

/// Metadata key carrying the `RobotError` kind across the wire.
pub const ERROR_KIND_KEY: &str = "robot-error-kind";
/// Metadata key carrying the interlock rule of an interlock error.
pub const INTERLOCK_KEY: &str = "robot-interlock";

pub fn pose_to_pb(p: &Isometry3<f64>) -> pb::Pose {
    let t = p.translation.vector;
    let q = p.rotation;
    pb::Pose {
        translation: Some(pb::Vec3 { x: t.x as f32, y: t.y as f32, z: t.z as f32 }),
        rotation: Some(pb::Quaternion { x: q.i as f32, y: q.j as f32, z: q.k as f32, w: q.w as f32 }),
    }
}

pub fn pose_from_pb(field: &str, p: Option<&pb::Pose>) -> RobotResult<Isometry3<f64>> {
    let p = p.ok_or_else(|| RobotError::invalid(field, "missing"))?;
    let t = p.translation.as_ref().ok_or_else(|| RobotError::invalid(format!("{field}.translation"), "missing"))?;
    let q = p.rotation.as_ref().ok_or_else(|| RobotError::invalid(format!("{field}.rotation"), "missing"))?;
    let raw = Quaternion::new(q.w as f64, q.x as f64, q.y as f64, q.z as f64);
    let tv = [t.x, t.y, t.z];
    if !tv.iter().all(|v| v.is_finite()) {
        return Err(RobotError::invalid(format!("{field}.translation"), "non-finite"));
    }
    if !(raw.coords.iter().all(|v| v.is_finite()) && raw.norm() > 1e-6) {
        return Err(RobotError::invalid(format!("{field}.rotation"), "not a usable quaternion"));
    }
    Ok(Isometry3::from_parts(Translation3::new(t.x as f64, t.y as f64, t.z as f64), UnitQuaternion::from_quaternion(raw)))
}

pub fn joints_from_pb(field: &str, j: &pb::JointPositions) -> RobotResult<JointVector> {
    <[f64; 6]>::try_from(j.positions.as_slice())
        .map_err(|_| RobotError::invalid(format!("{field}.positions"), format!("needs 6 values, got {}", j.positions.len())))
}

pub fn tool_to_pb(t: Option<ToolId>) -> pb::ToolId {
    match t {
        None => pb::ToolId::Unspecified,
        Some(ToolId::Parallel) => pb::ToolId::Parallel,
        Some(ToolId::Vacuum) => pb::ToolId::Vacuum,
    }
}

pub fn tool_from_pb(t: i32) -> Option<ToolId> {
    match pb::ToolId::try_from(t) {
        Ok(pb::ToolId::Parallel) => Some(ToolId::Parallel),
        Ok(pb::ToolId::Vacuum) => Some(ToolId::Vacuum),
        _ => None,
    }
}

pub fn changer_to_pb(s: &ToolChangerStatus) -> pb::ToolChangerStatus {
    pb::ToolChangerStatus {
        locked: s.locked,
        tool_present: s.tool_present,
        in_stand: s.in_stand,
        tool_id: tool_to_pb(s.tool_id) as i32,
        station: s.station.unwrap_or(0),
    }
}

pub fn changer_from_pb(s: &pb::ToolChangerStatus) -> ToolChangerStatus {
    ToolChangerStatus {
        locked: s.locked,
        tool_present: s.tool_present,
        in_stand: s.in_stand,
        tool_id: tool_from_pb(s.tool_id),
        station: (s.station != 0).then_some(s.station),
    }
}

pub fn state_to_pb(s: &RobotState) -> pb::RobotState {
    let (safety, reason) = match &s.safety {
        SafetyState::Normal => (pb::SafetyState::Normal, String::new()),
        SafetyState::ProtectiveStop { reason } => (pb::SafetyState::ProtectiveStop, reason.clone()),
    };
    pb::RobotState {
        joints: Some(pb::JointPositions { positions: s.joints.to_vec() }),
        tcp: Some(pose_to_pb(&s.tcp)),
        tool: tool_to_pb(s.tool) as i32,
        safety: safety as i32,
        safety_reason: reason,
        tool_changer: Some(changer_to_pb(&s.tool_changer)),
        controller_time_ms: s.controller_time.as_secs_f64() * 1e3,
    }
}

fn duration_ms(field: &str, ms: f64) -> RobotResult<Duration> {
    Duration::try_from_secs_f64(ms / 1e3).map_err(|_| RobotError::Comms { reason: format!("{field}: bad time {ms} ms") })
}

pub fn state_from_pb(s: &pb::RobotState) -> RobotResult<RobotState> {
    let comms = |what: &str| RobotError::Comms { reason: format!("controller sent a state without {what}") };
    let joints = joints_from_pb("joints", s.joints.as_ref().ok_or_else(|| comms("joints"))?)
        .map_err(|e| RobotError::Comms { reason: e.to_string() })?;
    // A NaN joint would reach the cell's motion checks as if it were an angle.
    if let Some(i) = joints.iter().position(|v| !v.is_finite()) {
        return Err(RobotError::Comms { reason: format!("controller sent a non-finite joints[{i}] = {}", joints[i]) });
    }
    let tcp = pose_from_pb("tcp", s.tcp.as_ref()).map_err(|e| RobotError::Comms { reason: e.to_string() })?;
    let safety = match pb::SafetyState::try_from(s.safety) {
        Ok(pb::SafetyState::ProtectiveStop) => SafetyState::ProtectiveStop { reason: s.safety_reason.clone() },
        _ => SafetyState::Normal,
    };
    Ok(RobotState {
        joints,
        tcp,
        tool: tool_from_pb(s.tool),
        safety,
        tool_changer: changer_from_pb(s.tool_changer.as_ref().ok_or_else(|| comms("tool_changer"))?),
        controller_time: duration_ms("controller_time_ms", s.controller_time_ms)?,
    })
}

pub fn points_to_le(points: &[[f32; 3]]) -> Vec<u8> {
    crate::planner::pack_xyz(points)
}

pub fn points_from_le(bytes: &[u8]) -> RobotResult<Vec<[f32; 3]>> {
    crate::planner::unpack_xyz(bytes)
        .ok_or_else(|| RobotError::Comms { reason: format!("cloud of {} bytes is not a multiple of 12", bytes.len()) })
}

/// A controller's captured frame as the client reads it.
pub fn captured_from_pb(f: &pb::CapturedFrame) -> RobotResult<CameraFrame> {
    Ok(CameraFrame {
        points: points_from_le(&f.xyz_le_f32)?,
        camera_to_base: pose_from_pb("camera_to_base", f.camera_to_base.as_ref())
            .map_err(|e| RobotError::Comms { reason: e.to_string() })?,
        controller_time: Duration::try_from_secs_f64(f.controller_time_ms / 1e3)
            .map_err(|_| RobotError::Comms { reason: "bad controller_time_ms".into() })?,
    })
}

/// A typed error as a gRPC status (code per the robot.proto header, kind in metadata).
pub fn error_to_status(e: &RobotError) -> Status {
    let (code, kind) = match e {
        RobotError::Interlock { .. } => (Code::FailedPrecondition, "interlock"),
        RobotError::NotReady { .. } => (Code::FailedPrecondition, "not_ready"),
        RobotError::Unreachable { .. } => (Code::OutOfRange, "unreachable"),
        RobotError::InvalidArgument { .. } => (Code::InvalidArgument, "invalid_argument"),
        RobotError::Timeout { .. } => (Code::DeadlineExceeded, "timeout"),
        RobotError::Comms { .. } => (Code::Unavailable, "comms"),
    };
    let message = match e {
        // The field leads the message, as for every gRPC error of the product.
        RobotError::InvalidArgument { field, reason } => format!("{field}: {reason}"),
        RobotError::Interlock { detail, .. } => detail.clone(),
        RobotError::NotReady { reason } | RobotError::Unreachable { reason } | RobotError::Comms { reason } => reason.clone(),
        RobotError::Timeout { .. } => e.to_string(),
    };
    let mut status = Status::new(code, message);
    status.metadata_mut().insert(ERROR_KIND_KEY, tonic::metadata::MetadataValue::from_static(kind));
    if let RobotError::Interlock { rule, .. } = e {
        status.metadata_mut().insert(INTERLOCK_KEY, tonic::metadata::MetadataValue::from_static(rule.name()));
    }
    status
}

/// A gRPC status back into the typed error the controller raised.
pub fn status_to_error(operation: &str, s: &Status, deadline: Duration) -> RobotError {
    let meta = |k: &str| s.metadata().get(k).and_then(|v| v.to_str().ok()).map(str::to_string);
    let message = s.message().to_string();
    match meta(ERROR_KIND_KEY).as_deref() {
        Some("interlock") => match meta(INTERLOCK_KEY).as_deref().and_then(Interlock::from_name) {
            Some(rule) => RobotError::Interlock { rule, detail: message },
            None => RobotError::Comms { reason: format!("{operation}: interlock without a known rule: {message}") },
        },
        Some("not_ready") => RobotError::NotReady { reason: message },
        Some("unreachable") => RobotError::Unreachable { reason: message },
        Some("invalid_argument") => {
            let (field, reason) = message.split_once(": ").unwrap_or(("", &message));
            RobotError::InvalidArgument { field: field.to_string(), reason: reason.to_string() }
        }
        // tonic reports a client-side deadline expiry as CANCELLED "Timeout expired".
        _ if s.code() == Code::DeadlineExceeded || (s.code() == Code::Cancelled && message.contains("Timeout expired")) => {
            RobotError::Timeout { operation: operation.to_string(), after: deadline }
        }
        _ => RobotError::Comms { reason: format!("{operation}: {} {message}", s.code()) },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_error_kind_survives_the_wire() {
        let d = Duration::from_secs(3);
        let errors = [
            RobotError::interlock(Interlock::StandOccupied, "station 2 already holds a tool"),
            RobotError::not_ready("protective stop: x"),
            RobotError::Unreachable { reason: "far".into() },
            RobotError::invalid("segments[1].pose", "non-finite pose"),
            RobotError::Timeout { operation: "MoveJoint".into(), after: d },
        ];
        for e in errors {
            let s = error_to_status(&e);
            assert_eq!(status_to_error("MoveJoint", &s, d), e, "{s:?}");
        }
        assert_eq!(error_to_status(&RobotError::invalid("width", "too wide")).code(), Code::InvalidArgument);
        assert_eq!(error_to_status(&RobotError::Unreachable { reason: String::new() }).code(), Code::OutOfRange);
        // A plain transport failure is a comms error; tonic's local deadline is a timeout.
        assert!(matches!(status_to_error("GetState", &Status::unavailable("connection refused"), d), RobotError::Comms { .. }));
        assert!(matches!(status_to_error("GetState", &Status::cancelled("Timeout expired"), d), RobotError::Timeout { .. }));
        let p = Isometry3::from_parts(Translation3::new(0.1, -0.2, 0.3), UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3));
        let back = pose_from_pb("p", Some(&pose_to_pb(&p))).unwrap();
        assert!((back.translation.vector - p.translation.vector).norm() < 1e-6 && back.rotation.angle_to(&p.rotation) < 1e-6);
        assert_eq!(points_from_le(&points_to_le(&[[1.0, 2.0, 3.0]])).unwrap(), vec![[1.0, 2.0, 3.0]]);
        assert!(points_from_le(&[0u8; 5]).is_err());
    }
}
