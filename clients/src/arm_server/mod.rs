//! The arm on the network: a tonic server for `multigrasp.v1.RobotController` over any
//! `RobotController` + `DepthCamera` (the simulated arm in practice), and `RemoteArm`, the
//! client a PLC-style program drives it with, itself a `RobotController`.
mod convert;
#[doc(hidden)]
pub mod fuzz_targets;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use multigrasp_api::v1 as pb;
use multigrasp_api::v1::robot_controller_client::RobotControllerClient;
use multigrasp_api::v1::robot_controller_server::{RobotController as RobotService, RobotControllerServer};
use nalgebra::Isometry3;
use tokio::net::TcpListener;
use tokio::sync::{Mutex, oneshot};
use tokio::task::JoinHandle;
use tonic::transport::{Channel, Endpoint, Server};
use tonic::{Request, Response, Status};

use crate::robot::*;
use convert::*;

/// Largest capture sent, bytes (a 1280×720 cloud is 11 MB).
pub const MAX_MESSAGE_BYTES: usize = 32 << 20;

/// Serves one arm and its camera; commands run one at a time, as on a controller.
pub struct ArmService<R, C> {
    robot: Arc<Mutex<R>>,
    camera: Arc<Mutex<C>>,
}

impl<R, C> ArmService<R, C> {
    pub fn new(robot: R, camera: C) -> Self {
        ArmService { robot: Arc::new(Mutex::new(robot)), camera: Arc::new(Mutex::new(camera)) }
    }
}

fn reply<T>(r: RobotResult<T>) -> Result<Response<T>, Status> {
    r.map(Response::new).map_err(|e| error_to_status(&e))
}

#[tonic::async_trait]
impl<R, C> RobotService for ArmService<R, C>
where
    R: RobotController + 'static,
    C: DepthCamera + 'static,
{
    async fn get_state(&self, _: Request<pb::GetStateRequest>) -> Result<Response<pb::RobotState>, Status> {
        reply(self.robot.lock().await.state().await.map(|s| state_to_pb(&s)))
    }
    async fn move_joint(&self, req: Request<pb::MoveJointRequest>) -> Result<Response<pb::RobotState>, Status> {
        let target = match req.into_inner().target {
            Some(pb::move_joint_request::Target::Joints(j)) => joints_from_pb("joints", &j).map(MoveTarget::Joints),
            Some(pb::move_joint_request::Target::Pose(p)) => pose_from_pb("pose", Some(&p)).map(MoveTarget::Pose),
            None => Err(RobotError::invalid("target", "set joints or pose")),
        };
        let target = target.map_err(|e| error_to_status(&e))?;
        reply(self.robot.lock().await.move_joint(target).await.map(|s| state_to_pb(&s)))
    }
    async fn move_linear(&self, req: Request<pb::MoveLinearRequest>) -> Result<Response<pb::RobotState>, Status> {
        let pose = pose_from_pb("pose", req.into_inner().pose.as_ref()).map_err(|e| error_to_status(&e))?;
        reply(self.robot.lock().await.move_linear(pose).await.map(|s| state_to_pb(&s)))
    }
    async fn move_path(&self, req: Request<pb::MovePathRequest>) -> Result<Response<pb::RobotState>, Status> {
        let mut path = Vec::new();
        for (i, seg) in req.into_inner().segments.iter().enumerate() {
            let kind = match pb::MotionKind::try_from(seg.kind) {
                Ok(pb::MotionKind::Joint) => MotionKind::Joint,
                Ok(pb::MotionKind::Linear) => MotionKind::Linear,
                _ => return Err(error_to_status(&RobotError::invalid(format!("segments[{i}].kind"), "JOINT or LINEAR"))),
            };
            let pose = pose_from_pb(&format!("segments[{i}].pose"), seg.pose.as_ref()).map_err(|e| error_to_status(&e))?;
            path.push(PathSegment { kind, pose });
        }
        reply(self.robot.lock().await.move_path(path).await.map(|s| state_to_pb(&s)))
    }
    async fn stop(&self, _: Request<pb::StopRequest>) -> Result<Response<pb::RobotState>, Status> {
        reply(self.robot.lock().await.stop().await.map(|s| state_to_pb(&s)))
    }
    async fn reset_protective_stop(&self, _: Request<pb::ResetProtectiveStopRequest>) -> Result<Response<pb::RobotState>, Status> {
        reply(self.robot.lock().await.reset_protective_stop().await.map(|s| state_to_pb(&s)))
    }
    async fn set_gripper(&self, req: Request<pb::SetGripperRequest>) -> Result<Response<pb::GripperStatus>, Status> {
        let width = req.into_inner().width;
        reply(self.robot.lock().await.set_gripper_width(width).await.map(gripper_to_pb))
    }
    async fn grip(&self, req: Request<pb::GripRequest>) -> Result<Response<pb::GripperStatus>, Status> {
        let force = req.into_inner().force;
        reply(self.robot.lock().await.grip(force).await.map(gripper_to_pb))
    }
    async fn get_gripper(&self, _: Request<pb::GetGripperRequest>) -> Result<Response<pb::GripperStatus>, Status> {
        reply(self.robot.lock().await.gripper_status().await.map(gripper_to_pb))
    }
    async fn get_vacuum(&self, _: Request<pb::GetVacuumRequest>) -> Result<Response<pb::VacuumStatus>, Status> {
        reply(self.robot.lock().await.vacuum_status().await.map(vacuum_to_pb))
    }
    async fn set_vacuum(&self, req: Request<pb::SetVacuumRequest>) -> Result<Response<pb::VacuumStatus>, Status> {
        let on = req.into_inner().on;
        reply(self.robot.lock().await.set_vacuum(on).await.map(vacuum_to_pb))
    }
    async fn get_tool_changer(&self, _: Request<pb::GetToolChangerRequest>) -> Result<Response<pb::ToolChangerStatus>, Status> {
        reply(self.robot.lock().await.tool_changer().await.map(|s| changer_to_pb(&s)))
    }
    async fn lock_tool_changer(&self, _: Request<pb::LockToolChangerRequest>) -> Result<Response<pb::ToolChangerStatus>, Status> {
        reply(self.robot.lock().await.lock_tool().await.map(|s| changer_to_pb(&s)))
    }
    async fn unlock_tool_changer(&self, _: Request<pb::UnlockToolChangerRequest>) -> Result<Response<pb::ToolChangerStatus>, Status> {
        reply(self.robot.lock().await.unlock_tool().await.map(|s| changer_to_pb(&s)))
    }
    async fn capture(&self, _: Request<pb::CaptureRequest>) -> Result<Response<pb::CapturedFrame>, Status> {
        reply(self.camera.lock().await.capture().await.map(|f| pb::CapturedFrame {
            xyz_le_f32: points_to_le(&f.points),
            camera_to_base: Some(pose_to_pb(&f.camera_to_base)),
            controller_time_ms: f.controller_time.as_secs_f64() * 1e3,
        }))
    }
}

fn gripper_to_pb(g: GripperStatus) -> pb::GripperStatus {
    pb::GripperStatus { width: g.width, force: g.force, object_detected: g.object_detected }
}

fn vacuum_to_pb(v: VacuumStatus) -> pb::VacuumStatus {
    pb::VacuumStatus { on: v.on, pressure_kpa: v.pressure_kpa, part_present: v.part_present }
}

#[derive(Debug, thiserror::Error)]
pub enum ArmServerError {
    #[error("cannot bind {addr}: {source}")]
    Bind { addr: SocketAddr, source: std::io::Error },
    #[error("transport: {0}")]
    Transport(#[from] tonic::transport::Error),
}

/// A running arm server; dropping the handle without `shutdown` leaves it running.
pub struct ArmServerHandle {
    pub addr: SocketAddr,
    shutdown: Option<oneshot::Sender<()>>,
    task: JoinHandle<Result<(), tonic::transport::Error>>,
}

impl ArmServerHandle {
    pub async fn shutdown(mut self) -> Result<(), ArmServerError> {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        match (&mut self.task).await {
            Ok(r) => Ok(r?),
            // The task was aborted or panicked: nothing left to stop.
            Err(_) => Ok(()),
        }
    }
}

/// Binds `addr` (port 0 picks one) and serves the arm.
pub async fn serve<R, C>(addr: SocketAddr, robot: R, camera: C) -> Result<ArmServerHandle, ArmServerError>
where
    R: RobotController + 'static,
    C: DepthCamera + 'static,
{
    let listener = TcpListener::bind(addr).await.map_err(|source| ArmServerError::Bind { addr, source })?;
    let local = listener.local_addr().map_err(|source| ArmServerError::Bind { addr, source })?;
    let service = RobotControllerServer::new(ArmService::new(robot, camera))
        .max_encoding_message_size(MAX_MESSAGE_BYTES)
        .max_decoding_message_size(MAX_MESSAGE_BYTES);
    let (tx, rx) = oneshot::channel::<()>();
    let incoming = tokio_stream::wrappers::TcpListenerStream::new(listener);
    let task = tokio::spawn(Server::builder().add_service(service).serve_with_incoming_shutdown(incoming, async {
        let _ = rx.await;
    }));
    Ok(ArmServerHandle { addr: local, shutdown: Some(tx), task })
}

/// A remote arm over gRPC; every call carries `deadline`.
#[derive(Clone)]
pub struct RemoteArm {
    inner: RobotControllerClient<Channel>,
    deadline: Duration,
}

impl RemoteArm {
    pub async fn connect(endpoint: &str, deadline: Duration) -> RobotResult<RemoteArm> {
        let channel = Endpoint::from_shared(endpoint.to_string())
            .map_err(|e| RobotError::invalid("endpoint", e.to_string()))?
            .connect_timeout(deadline)
            .connect()
            .await
            .map_err(|e| RobotError::Comms { reason: format!("connect {endpoint}: {e}") })?;
        let inner =
            RobotControllerClient::new(channel).max_decoding_message_size(MAX_MESSAGE_BYTES).max_encoding_message_size(MAX_MESSAGE_BYTES);
        Ok(RemoteArm { inner, deadline })
    }

    fn request<T>(&self, msg: T) -> Request<T> {
        let mut r = Request::new(msg);
        r.set_timeout(self.deadline);
        r
    }

    fn fail(&self, op: &str) -> impl Fn(Status) -> RobotError + '_ {
        let op = op.to_string();
        move |s| status_to_error(&op, &s, self.deadline)
    }
}

impl RobotController for RemoteArm {
    async fn state(&mut self) -> RobotResult<RobotState> {
        let r = self.request(pb::GetStateRequest {});
        let s = self.inner.clone().get_state(r).await.map_err(self.fail("GetState"))?;
        state_from_pb(s.get_ref())
    }
    async fn move_joint(&mut self, target: MoveTarget) -> RobotResult<RobotState> {
        let target = match target {
            MoveTarget::Joints(q) => pb::move_joint_request::Target::Joints(pb::JointPositions { positions: q.to_vec() }),
            MoveTarget::Pose(p) => pb::move_joint_request::Target::Pose(pose_to_pb(&p)),
        };
        let r = self.request(pb::MoveJointRequest { target: Some(target) });
        let s = self.inner.clone().move_joint(r).await.map_err(self.fail("MoveJoint"))?;
        state_from_pb(s.get_ref())
    }
    async fn move_linear(&mut self, pose: Isometry3<f64>) -> RobotResult<RobotState> {
        let r = self.request(pb::MoveLinearRequest { pose: Some(pose_to_pb(&pose)) });
        let s = self.inner.clone().move_linear(r).await.map_err(self.fail("MoveLinear"))?;
        state_from_pb(s.get_ref())
    }
    async fn move_path(&mut self, path: Vec<PathSegment>) -> RobotResult<RobotState> {
        let segments = path
            .iter()
            .map(|s| pb::PathSegment {
                kind: match s.kind {
                    MotionKind::Joint => pb::MotionKind::Joint,
                    MotionKind::Linear => pb::MotionKind::Linear,
                } as i32,
                pose: Some(pose_to_pb(&s.pose)),
            })
            .collect();
        let r = self.request(pb::MovePathRequest { segments });
        let s = self.inner.clone().move_path(r).await.map_err(self.fail("MovePath"))?;
        state_from_pb(s.get_ref())
    }
    async fn stop(&mut self) -> RobotResult<RobotState> {
        let r = self.request(pb::StopRequest {});
        let s = self.inner.clone().stop(r).await.map_err(self.fail("Stop"))?;
        state_from_pb(s.get_ref())
    }
    async fn reset_protective_stop(&mut self) -> RobotResult<RobotState> {
        let r = self.request(pb::ResetProtectiveStopRequest {});
        let s = self.inner.clone().reset_protective_stop(r).await.map_err(self.fail("ResetProtectiveStop"))?;
        state_from_pb(s.get_ref())
    }
    async fn set_gripper_width(&mut self, width: f64) -> RobotResult<GripperStatus> {
        let r = self.request(pb::SetGripperRequest { width });
        let g = self.inner.clone().set_gripper(r).await.map_err(self.fail("SetGripper"))?.into_inner();
        Ok(GripperStatus { width: g.width, force: g.force, object_detected: g.object_detected })
    }
    async fn grip(&mut self, force: f64) -> RobotResult<GripperStatus> {
        let r = self.request(pb::GripRequest { force });
        let g = self.inner.clone().grip(r).await.map_err(self.fail("Grip"))?.into_inner();
        Ok(GripperStatus { width: g.width, force: g.force, object_detected: g.object_detected })
    }
    async fn gripper_status(&mut self) -> RobotResult<GripperStatus> {
        let r = self.request(pb::GetGripperRequest {});
        let g = self.inner.clone().get_gripper(r).await.map_err(self.fail("GetGripper"))?.into_inner();
        Ok(GripperStatus { width: g.width, force: g.force, object_detected: g.object_detected })
    }
    async fn set_vacuum(&mut self, on: bool) -> RobotResult<VacuumStatus> {
        let r = self.request(pb::SetVacuumRequest { on });
        let v = self.inner.clone().set_vacuum(r).await.map_err(self.fail("SetVacuum"))?.into_inner();
        Ok(VacuumStatus { on: v.on, pressure_kpa: v.pressure_kpa, part_present: v.part_present })
    }
    async fn vacuum_status(&mut self) -> RobotResult<VacuumStatus> {
        let r = self.request(pb::GetVacuumRequest {});
        let v = self.inner.clone().get_vacuum(r).await.map_err(self.fail("GetVacuum"))?.into_inner();
        Ok(VacuumStatus { on: v.on, pressure_kpa: v.pressure_kpa, part_present: v.part_present })
    }
    async fn tool_changer(&mut self) -> RobotResult<ToolChangerStatus> {
        let r = self.request(pb::GetToolChangerRequest {});
        let s = self.inner.clone().get_tool_changer(r).await.map_err(self.fail("GetToolChanger"))?;
        Ok(changer_from_pb(s.get_ref()))
    }
    async fn lock_tool(&mut self) -> RobotResult<ToolChangerStatus> {
        let r = self.request(pb::LockToolChangerRequest {});
        let s = self.inner.clone().lock_tool_changer(r).await.map_err(self.fail("LockToolChanger"))?;
        Ok(changer_from_pb(s.get_ref()))
    }
    async fn unlock_tool(&mut self) -> RobotResult<ToolChangerStatus> {
        let r = self.request(pb::UnlockToolChangerRequest {});
        let s = self.inner.clone().unlock_tool_changer(r).await.map_err(self.fail("UnlockToolChanger"))?;
        Ok(changer_from_pb(s.get_ref()))
    }
}

impl DepthCamera for RemoteArm {
    async fn capture(&mut self) -> RobotResult<CameraFrame> {
        let r = self.request(pb::CaptureRequest {});
        let f = self.inner.clone().capture(r).await.map_err(self.fail("Capture"))?.into_inner();
        captured_from_pb(&f)
    }
}
