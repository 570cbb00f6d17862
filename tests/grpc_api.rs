//! The gRPC API end to end against a real server on a loopback port.

mod common;

use std::time::Duration;

use common::*;
use futures::StreamExt;
use multigrasp_api::v1 as pb;
use tonic::Code;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plan_streams_maps_vacuum_parallel_switching_summary_in_order() {
    let server = start_server(&test_config()).await;
    let mut c = client(server.addr).await;
    let mut req = cloud_request("scene-1", 7, &scene_points(20_000, 1));
    req.options = Some(pb::PlanOptions { return_maps: true, max_grasps_per_gripper: 15, ..Default::default() });
    req.camera_to_base = Some(pb::Pose {
        translation: Some(pb::Vec3 { x: 0.5, y: 0.0, z: 0.9 }),
        rotation: Some(pb::Quaternion { x: 1.0, y: 0.0, z: 0.0, w: 0.0 }),
    });
    let mut stream = c.plan(req).await.unwrap().into_inner();
    let mut kinds = Vec::new();
    let mut vacuum = Vec::new();
    let mut summary = None;
    let mut switching = None;
    while let Some(ev) = stream.next().await {
        let ev = ev.unwrap();
        assert_eq!((ev.frame_id.as_str(), ev.sequence), ("scene-1", 7));
        match ev.event.unwrap() {
            pb::plan_event::Event::Maps(m) => {
                assert_eq!(m.points_xyz_le_f32.len(), m.num_points as usize * 12);
                assert_eq!(m.gripper_u8.len(), m.num_points as usize);
                kinds.push("maps");
            }
            pb::plan_event::Event::VacuumGrasps(s) => {
                vacuum = s.grasps;
                kinds.push("vacuum");
            }
            pb::plan_event::Event::ParallelGrasps(s) => {
                assert!(s.grasps.len() <= 15);
                kinds.push("parallel");
            }
            pb::plan_event::Event::Switching(s) => {
                switching = Some(s);
                kinds.push("switching");
            }
            pb::plan_event::Event::Summary(s) => {
                summary = Some(s);
                kinds.push("summary");
            }
        }
    }
    assert_eq!(kinds, ["maps", "vacuum", "parallel", "switching", "summary"]);
    // The box top and the sphere caps are flat enough for the cup.
    assert!(!vacuum.is_empty());
    assert!(vacuum.len() <= 15);
    assert!(vacuum.windows(2).all(|w| w[0].score >= w[1].score));
    let g = &vacuum[0];
    assert_eq!(g.gripper, pb::GripperType::Vacuum as i32);
    assert!(g.object_id >= 0);
    // Base frame: rotated 180° about x, so z_base = 0.9 - z_cam.
    let base = g.pose_in_base.as_ref().unwrap().translation.as_ref().unwrap();
    let cam = g.position.as_ref().unwrap();
    assert!((base.z - (0.9 - cam.z)).abs() < 1e-4);
    let s = summary.unwrap();
    assert_eq!(s.used_points, 20_000);
    assert_eq!(s.planner, "analytic");
    assert!(s.stages.iter().any(|t| t.stage == "normals"));
    let sw = switching.unwrap();
    assert_eq!(sw.policy, pb::SwitchingPolicy::Zscore as i32);
    assert!(sw.recommended_pick.is_some());
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn model_info_health_and_reflection() {
    let server = start_server(&test_config()).await;
    let mut c = client(server.addr).await;
    let info = c.get_model_info(pb::GetModelInfoRequest {}).await.unwrap().into_inner();
    assert_eq!(info.planner, "analytic");
    assert_eq!(info.parameter_count, 0);
    assert!(!info.has_selector);
    assert_eq!(info.grippers.len(), 2);
    assert!(info.limits.unwrap().max_message_bytes >= 1280 * 720 * 12);

    let channel = tonic::transport::Channel::from_shared(format!("http://{}", server.addr)).unwrap().connect().await.unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
    let status =
        health.check(tonic_health::pb::HealthCheckRequest { service: "multigrasp.v1.GraspPlanner".into() }).await.unwrap().into_inner();
    assert_eq!(status.status, tonic_health::pb::health_check_response::ServingStatus::Serving as i32);

    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::{
        ServerReflectionRequest, server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
    };
    let mut refl = ServerReflectionClient::new(channel);
    let req = ServerReflectionRequest { host: String::new(), message_request: Some(MessageRequest::ListServices(String::new())) };
    let mut resp = refl.server_reflection_info(futures::stream::iter([req])).await.unwrap().into_inner();
    let first = resp.next().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(list)) = first.message_response else { panic!("no service list") };
    let mut names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    names.sort();
    // Exactly what this port serves: RobotController shares the proto package but is served
    // by the robot-cell side, so it must be neither listed nor described here.
    assert_eq!(
        names,
        [
            "grpc.health.v1.Health",
            "grpc.reflection.v1.ServerReflection",
            "grpc.reflection.v1alpha.ServerReflection",
            "multigrasp.v1.GraspPlanner"
        ],
    );
    let describe = |symbol: &str| ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::FileContainingSymbol(symbol.into())),
    };
    let mut resp = refl
        .server_reflection_info(futures::stream::iter([describe("multigrasp.v1.GraspPlanner"), describe("multigrasp.v1.RobotController")]))
        .await
        .unwrap()
        .into_inner();
    let planner = resp.next().await.unwrap().unwrap().message_response;
    assert!(matches!(planner, Some(MessageResponse::FileDescriptorResponse(ref f)) if !f.file_descriptor_proto.is_empty()), "{planner:?}");
    // tonic's reflection ends the stream with NOT_FOUND for an unknown symbol.
    match resp.next().await.unwrap() {
        Err(status) => assert_eq!(status.code(), Code::NotFound, "{status:?}"),
        Ok(_) => panic!("RobotController must not be described on the planner port"),
    }
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_reports_not_serving_while_draining() {
    let mut config = test_config();
    config.server.shutdown_grace_ms = 2_000;
    let server = start_server(&config).await;
    let channel = tonic::transport::Channel::from_shared(format!("http://{}", server.addr)).unwrap().connect().await.unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
    // A long-lived stream keeps the server draining (not stopped) for a while.
    let mut c = client(server.addr).await;
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let mut answers = c.plan_stream(tokio_stream::wrappers::ReceiverStream::new(rx)).await.unwrap().into_inner();
    tx.send(cloud_request("a", 0, &scene_points(2_000, 3))).await.unwrap();
    assert!(answers.next().await.unwrap().unwrap().error.is_none());
    let watch = tokio::spawn(async move {
        let req = tonic_health::pb::HealthCheckRequest { service: "multigrasp.v1.GraspPlanner".into() };
        let mut stream = health.watch(req).await.unwrap().into_inner();
        let mut seen = Vec::new();
        while let Some(Ok(s)) = stream.next().await {
            seen.push(s.status);
            if s.status == tonic_health::pb::health_check_response::ServingStatus::NotServing as i32 {
                break;
            }
        }
        seen
    });
    tokio::time::sleep(Duration::from_millis(100)).await;
    let shutdown = tokio::spawn(server.shutdown());
    let seen = tokio::time::timeout(Duration::from_secs(5), watch).await.unwrap().unwrap();
    assert_eq!(seen.last(), Some(&(tonic_health::pb::health_check_response::ServingStatus::NotServing as i32)));
    // The draining server ends the open stream with UNAVAILABLE.
    let end = tokio::time::timeout(Duration::from_secs(5), answers.next()).await.unwrap();
    match end {
        Some(Err(s)) => assert_eq!(s.code(), Code::Unavailable),
        other => panic!("expected UNAVAILABLE, got {other:?}"),
    }
    drop(tx);
    tokio::time::timeout(Duration::from_secs(10), shutdown).await.unwrap().unwrap().unwrap();
}

/// All grasps of a streamed plan, parallel then vacuum.
async fn plan_grasps(
    c: &mut pb::grasp_planner_client::GraspPlannerClient<tonic::transport::Channel>,
    req: pb::PlanRequest,
) -> (Vec<pb::Grasp>, Vec<pb::Grasp>) {
    let mut stream = c.plan(req).await.unwrap().into_inner();
    let (mut parallel, mut vacuum) = (Vec::new(), Vec::new());
    while let Some(ev) = stream.next().await {
        match ev.unwrap().event.unwrap() {
            pb::plan_event::Event::ParallelGrasps(s) => parallel = s.grasps,
            pb::plan_event::Event::VacuumGrasps(s) => vacuum = s.grasps,
            _ => {}
        }
    }
    (parallel, vacuum)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn approach_limit_keeps_grasps_within_the_cone() {
    let server = start_server(&test_config()).await;
    let mut c = client(server.addr).await;
    let points = scene_points(20_000, 1);
    let limited = |reference: pb::Vec3, parallel_max_angle: f32, vacuum_max_angle: f32| {
        let mut req = cloud_request("limit", 1, &points);
        req.options = Some(pb::PlanOptions {
            approach_limit: Some(pb::ApproachLimit { reference: Some(reference), parallel_max_angle, vacuum_max_angle }),
            ..Default::default()
        });
        req
    };
    let angle = |g: &pb::Grasp, r: [f32; 3]| {
        let a = g.approach.unwrap();
        ((a.x * r[0] + a.y * r[1] + a.z * r[2]) / (a.x * a.x + a.y * a.y + a.z * a.z).sqrt()).clamp(-1.0, 1.0).acos()
    };
    let (all_parallel, all_vacuum) = plan_grasps(&mut c, cloud_request("all", 0, &points)).await;
    assert!(!all_parallel.is_empty() && !all_vacuum.is_empty());
    // The scene has grasps outside the cones below, so the limit has something to drop.
    assert!(all_vacuum.iter().any(|g| angle(g, [0.0, 0.0, 1.0]) > 0.3));
    // The camera looks along +z: grasps from the camera's side approach along +z.
    let (parallel, vacuum) = plan_grasps(&mut c, limited(pb::Vec3 { x: 0.0, y: 0.0, z: 2.0 }, 0.6, 0.3)).await;
    assert!(!vacuum.is_empty());
    assert!(vacuum.iter().all(|g| angle(g, [0.0, 0.0, 1.0]) <= 0.3 + 1e-4));
    assert!(parallel.iter().all(|g| angle(g, [0.0, 0.0, 1.0]) <= 0.6 + 1e-4));
    // From behind the table nothing qualifies; a zero angle is no limit for that gripper.
    let (parallel, vacuum) = plan_grasps(&mut c, limited(pb::Vec3 { x: 0.0, y: 0.0, z: -1.0 }, 0.0, 0.3)).await;
    assert!(vacuum.is_empty());
    assert_eq!(parallel.len(), all_parallel.len());
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn per_object_cap_spreads_the_grasps_over_the_instances() {
    let server = start_server(&test_config()).await;
    let mut c = client(server.addr).await;
    let points = scene_points(20_000, 1);
    let capped = |cap: u32| {
        let mut req = cloud_request("cap", 1, &points);
        req.options = Some(pb::PlanOptions { max_grasps_per_object: cap, ..Default::default() });
        req
    };
    let most_per_object = |grasps: &[pb::Grasp]| {
        let mut n: std::collections::BTreeMap<i32, usize> = std::collections::BTreeMap::new();
        for g in grasps.iter().filter(|g| g.object_id >= 0) {
            *n.entry(g.object_id).or_insert(0) += 1;
        }
        n.values().copied().max().unwrap_or(0)
    };
    let (parallel, vacuum) = plan_grasps(&mut c, cloud_request("all", 0, &points)).await;
    // Uncapped, some instance holds several grasps of a gripper, so the cap has work to do.
    assert!(most_per_object(&parallel).max(most_per_object(&vacuum)) > 1);
    let (parallel, vacuum) = plan_grasps(&mut c, capped(1)).await;
    assert!(!parallel.is_empty() || !vacuum.is_empty());
    assert!(most_per_object(&parallel) <= 1 && most_per_object(&vacuum) <= 1);
    server.shutdown().await.unwrap();
}
