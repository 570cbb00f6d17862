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

/// A loopback port nobody listens on right now.
pub fn free_port() -> SocketAddr {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    l.local_addr().expect("addr")
}

/// A `multigrasp serve` process (analytic planner, no metrics port) on `addr`, with extra
/// environment (configuration overrides such as `MULTIGRASP_BATCHER__QUEUE_CAPACITY`).
pub fn spawn_server_process(addr: SocketAddr, env: &[(&str, &str)]) -> tokio::process::Child {
    tokio::process::Command::new(env!("CARGO_BIN_EXE_multigrasp"))
        .args(["serve", "--no-metrics", "--planner", "analytic", "--listen", &addr.to_string()])
        .env_remove("MULTIGRASP_CONFIG")
        .envs(env.iter().copied())
        .env("RUST_LOG", "warn")
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .expect("start multigrasp serve")
}

/// Waits (at most a minute) for a server process to answer on `addr`.
pub async fn wait_until_serving(addr: SocketAddr) {
    let give_up = std::time::Instant::now() + std::time::Duration::from_secs(60);
    loop {
        let answered = match GraspPlannerClient::connect(format!("http://{addr}")).await {
            Ok(mut c) => c.get_model_info(pb::GetModelInfoRequest {}).await.map(|_| ()).map_err(|e| e.to_string()),
            Err(e) => Err(e.to_string()),
        };
        match answered {
            Ok(()) => return,
            Err(e) => assert!(std::time::Instant::now() < give_up, "{addr} did not start: {e}"),
        }
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
}
