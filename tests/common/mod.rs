//! Shared helpers of the integration tests: a real server on an ephemeral loopback port.
#![allow(dead_code)]

use std::net::SocketAddr;

use multigrasp::config::Config;
use multigrasp::planner::build_planner;
use multigrasp::server::{ServerHandle, start};
use multigrasp_api::v1 as pb;
use multigrasp_api::v1::grasp_planner_client::GraspPlannerClient;
use multigrasp_geometry::synthetic::tabletop_scene;
use tonic::transport::Channel;

/// A config for tests: ephemeral port, no metrics listener.
pub fn test_config() -> Config {
    let mut c = Config::default();
    c.server.listen = SocketAddr::from(([127, 0, 0, 1], 0));
    c.server.metrics_enabled = false;
    c.server.shutdown_grace_ms = 5_000;
    // The API tests pin the analytic planner (fast, deterministic); tests/multigraspnet.rs
    // covers the learned default.
    c.planner.kind = multigrasp::config::PlannerKind::Analytic;
    c
}

pub async fn start_server(config: &Config) -> ServerHandle {
    start(config, build_planner(config).expect("planner")).await.expect("server starts")
}

pub async fn client(addr: SocketAddr) -> GraspPlannerClient<Channel> {
    GraspPlannerClient::connect(format!("http://{addr}"))
        .await
        .expect("connect")
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20)
}

pub fn xyz_bytes(points: &[[f32; 3]]) -> Vec<u8> {
    points.iter().flatten().flat_map(|v| v.to_le_bytes()).collect()
}

/// A synthetic table-top frame (camera at the origin, table 0.6 m away).
pub fn scene_points(n: usize, seed: u64) -> Vec<[f32; 3]> {
    tabletop_scene(n, 0.0005, seed).expect("synthetic scene").points
}

pub fn cloud_request(frame_id: &str, sequence: u64, points: &[[f32; 3]]) -> pb::PlanRequest {
    pb::PlanRequest {
        frame_id: frame_id.into(),
        sequence,
        input: Some(pb::plan_request::Input::Cloud(pb::PointCloud { xyz_le_f32: xyz_bytes(points), ..Default::default() })),
        ..Default::default()
    }
}

/// Sends `frames` on one `PlanStream` and collects every answer (panics on a stream error).
pub async fn plan_stream_all(c: &mut GraspPlannerClient<Channel>, frames: Vec<pb::PlanRequest>) -> Vec<pb::FramePlan> {
    use futures::StreamExt;
    c.plan_stream(futures::stream::iter(frames))
        .await
        .expect("PlanStream call")
        .into_inner()
        .map(|r| r.expect("PlanStream answer"))
        .collect()
        .await
}
