//! The robot-controller interface of the cell (SPEC §7): one arm, a parallel gripper and a
//! vacuum gripper on an automatic tool changer, and the cell's depth camera.
//!
//! Async (tokio) because real controllers are remote: every call is a network round trip
//! that may time out. Futures are `Send` so cells run on a multi-threaded runtime.
mod error;
mod types;

use std::future::Future;

use nalgebra::Isometry3;

pub use error::{Interlock, RobotError};
pub use types::*;

pub type RobotResult<T> = Result<T, RobotError>;

pub trait RobotController: Send {
    fn state(&mut self) -> impl Future<Output = RobotResult<RobotState>> + Send;
    /// Joint-interpolated move (fastest between distant poses).
    fn move_joint(&mut self, target: MoveTarget) -> impl Future<Output = RobotResult<RobotState>> + Send;
    /// Straight-line TCP move (into and out of grasps and stands).
    fn move_linear(&mut self, pose: Isometry3<f64>) -> impl Future<Output = RobotResult<RobotState>> + Send;
    /// Segments executed one after another as one motion; stops at the first refused one.
    fn move_path(&mut self, path: Vec<PathSegment>) -> impl Future<Output = RobotResult<RobotState>> + Send;
    fn stop(&mut self) -> impl Future<Output = RobotResult<RobotState>> + Send;
    fn reset_protective_stop(&mut self) -> impl Future<Output = RobotResult<RobotState>> + Send;
    /// Moves the parallel fingers to an opening, m.
    fn set_gripper_width(&mut self, width: f64) -> impl Future<Output = RobotResult<GripperStatus>> + Send;
    /// Closes the parallel fingers with `force`, N, until they stop.
    fn grip(&mut self, force: f64) -> impl Future<Output = RobotResult<GripperStatus>> + Send;
    fn gripper_status(&mut self) -> impl Future<Output = RobotResult<GripperStatus>> + Send;
    fn set_vacuum(&mut self, on: bool) -> impl Future<Output = RobotResult<VacuumStatus>> + Send;
    fn vacuum_status(&mut self) -> impl Future<Output = RobotResult<VacuumStatus>> + Send;
    fn tool_changer(&mut self) -> impl Future<Output = RobotResult<ToolChangerStatus>> + Send;
    fn lock_tool(&mut self) -> impl Future<Output = RobotResult<ToolChangerStatus>> + Send;
    fn unlock_tool(&mut self) -> impl Future<Output = RobotResult<ToolChangerStatus>> + Send;

    /// Takes the tool of `station`: approach above the stand → straight in → lock → verify
    /// (locked, the expected tool present) → retreat with the tool.
    fn attach_tool(&mut self, station: &ToolStation, offsets: &ToolOffsets) -> impl Future<Output = RobotResult<ToolChangerStatus>> + Send
    where
        Self: Sized,
    {
        let station = station.clone();
        let to_tcp_empty = offsets.coupler_to_tcp(None);
        let to_tcp_tool = offsets.coupler_to_tcp(Some(station.tool));
        async move {
            let state = self.state().await?;
            if let Some(t) = state.tool {
                return Err(RobotError::not_ready(format!(
                    "attach {} at station {}: the {} tool is still mounted",
                    station.tool.name(),
                    station.id,
                    t.name()
                )));
            }
            if state.tool_changer.locked {
                // An empty coupler must be open to take a tool plate.
                self.unlock_tool().await?;
            }
            let docked = dock(self, &station, to_tcp_empty).await?;
            verified(docked.in_stand && docked.tool_present && docked.tool_id == Some(station.tool), || {
                format!("attach at station {}: expected the {} tool in the stand, sensors say {docked:?}", station.id, station.tool.name())
            })?;
            let locked = self.lock_tool().await?;
            verified(locked.locked && locked.tool_id == Some(station.tool), || {
                format!("attach at station {}: lock not verified: {locked:?}", station.id)
            })?;
            let after = retreat(self, &station, to_tcp_tool).await?;
            verified(after.locked && after.tool_present && after.tool_id == Some(station.tool) && !after.in_stand, || {
                format!("attach at station {}: tool lost on retreat: {after:?}", station.id)
            })?;
            Ok(after)
        }
    }

    /// Leaves the mounted tool in `station`: approach → straight in → unlock → verify →
    /// retreat without the tool.
    fn detach_tool(&mut self, station: &ToolStation, offsets: &ToolOffsets) -> impl Future<Output = RobotResult<ToolChangerStatus>> + Send
    where
        Self: Sized,
    {
        let station = station.clone();
        let to_tcp_empty = offsets.coupler_to_tcp(None);
        let to_tcp_tool = offsets.coupler_to_tcp(Some(station.tool));
        async move {
            let state = self.state().await?;
            if state.tool != Some(station.tool) {
                return Err(RobotError::not_ready(format!(
                    "detach at station {} (the {} stand): mounted tool is {:?}",
                    station.id,
                    station.tool.name(),
                    state.tool
                )));
            }
            let docked = dock(self, &station, to_tcp_tool).await?;
            verified(docked.in_stand && docked.station == Some(station.id), || {
                format!("detach at station {}: not docked: {docked:?}", station.id)
            })?;
            let unlocked = self.unlock_tool().await?;
            verified(!unlocked.locked, || format!("detach at station {}: unlock not verified", station.id))?;
            let after = retreat(self, &station, to_tcp_empty).await?;
            verified(!after.tool_present && after.tool_id.is_none(), || {
                format!("detach at station {}: tool still on the coupler after retreat: {after:?}", station.id)
            })?;
            Ok(after)
        }
    }
}

/// Joint move above `station`, then straight into its dock; the changer's sensors there.
/// `to_tcp` is the coupler → TCP offset of what the coupler carries on the way in.
async fn dock<R: RobotController>(robot: &mut R, station: &ToolStation, to_tcp: Isometry3<f64>) -> RobotResult<ToolChangerStatus> {
    robot
        .move_path(vec![
            PathSegment { kind: MotionKind::Joint, pose: station.approach() * to_tcp },
            PathSegment { kind: MotionKind::Linear, pose: station.dock * to_tcp },
        ])
        .await?;
    robot.tool_changer().await
}

/// Straight back out of the dock to the approach pose; the changer's sensors there.
async fn retreat<R: RobotController>(robot: &mut R, station: &ToolStation, to_tcp: Isometry3<f64>) -> RobotResult<ToolChangerStatus> {
    robot.move_linear(station.approach() * to_tcp).await?;
    robot.tool_changer().await
}

/// A sensor check of a tool change: `NotReady` with `what` when it fails.
fn verified(ok: bool, what: impl FnOnce() -> String) -> RobotResult<()> {
    if ok { Ok(()) } else { Err(RobotError::not_ready(what())) }
}

/// The cell's depth camera.
pub trait DepthCamera: Send {
    fn capture(&mut self) -> impl Future<Output = RobotResult<CameraFrame>> + Send;
}
