//! Every bad input gets the right status, a message naming the field, and the server keeps
//! serving.

mod common;

use std::time::Duration;

use common::*;
use futures::StreamExt;
use multigrasp_api::v1 as pb;
use multigrasp_api::v1::grasp_planner_client::GraspPlannerClient;
use tonic::Code;
use tonic::transport::Channel;

/// The raw HTTP/2 service under [`deadline_blind_client`].
type RawService = tower::util::BoxCloneService<
    tonic::codegen::http::Request<tonic::body::Body>,
    tonic::codegen::http::Response<tonic::body::Body>,
    hyper_util::client::legacy::Error,
>;

/// A planner client that sends `grpc-timeout` but does not enforce it itself (tonic's
/// `Channel` does, racing the server's answer with CANCELLED "Timeout expired"), so a test
/// sees the status the server gives a frame whose deadline passed.
fn deadline_blind_client(addr: std::net::SocketAddr) -> GraspPlannerClient<RawService> {
    use hyper_util::client::legacy::Client;
    use hyper_util::rt::TokioExecutor;
    let http2 = Client::builder(TokioExecutor::new()).http2_only(true).build_http();
    let svc = tower::service_fn(move |mut req: tonic::codegen::http::Request<tonic::body::Body>| {
        let uri = format!("http://{addr}{}", req.uri().path());
        *req.uri_mut() = uri.parse().expect("a socket address and a path form a URI");
        let answer = http2.request(req);
        async move { Ok::<_, hyper_util::client::legacy::Error>(answer.await?.map(tonic::body::Body::new)) }
    });
    GraspPlannerClient::new(tower::util::BoxCloneService::new(svc)).max_decoding_message_size(64 << 20).max_encoding_message_size(64 << 20)
}

/// The status the server gives a `Plan` call that must fail on its deadline, sent through
/// [`deadline_blind_client`].
async fn late_frame_status(addr: std::net::SocketAddr, req: tonic::Request<pb::PlanRequest>) -> tonic::Status {
    match deadline_blind_client(addr).plan(req).await {
        Err(status) => status,
        Ok(answer) => answer.into_inner().next().await.expect("an answer").expect_err("the late frame is refused"),
    }
}

/// First status of a `Plan` call that must fail: the call itself or the first stream item.
async fn plan_status(c: &mut GraspPlannerClient<Channel>, req: tonic::Request<pb::PlanRequest>) -> tonic::Status {
    plan_status_or_ok(c, req).await.expect("the request succeeded")
}

fn depth_request(width: u32, height: u32, bytes: usize, fx: f32) -> pb::PlanRequest {
    pb::PlanRequest {
        input: Some(pb::plan_request::Input::Depth(pb::DepthImage {
            width,
            height,
            depth_le_u16: [0xB0u8, 0x04].into_iter().cycle().take(bytes).collect(),
            intrinsics: Some(pb::CameraIntrinsics { fx, fy: 600.0, cx: 320.0, cy: 180.0 }),
            depth_scale: 1000.0,
        })),
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_inputs_get_the_right_status_and_the_server_keeps_serving() {
    let mut config = test_config();
    config.limits.max_points = 50_000;
    config.limits.max_message_bytes = 1 << 20;
    // A 64 × 36 depth image is the largest the server takes; 64 × 37 is over the limit.
    config.limits.max_depth_pixels = 64 * 36;
    let server = start_server(&config).await;
    let mut c = client(server.addr).await;
    let good = scene_points(2_000, 5);

    let mut nan = vec![[f32::NAN, 0.0, 0.5]; 100];
    nan.push([0.0, 0.0, f32::INFINITY]);
    let mut odd = cloud_request("odd", 0, &good[..10]);
    if let Some(pb::plan_request::Input::Cloud(cl)) = &mut odd.input {
        cl.xyz_le_f32.truncate(115);
    }
    let mut bad_enum = cloud_request("enum", 0, &good);
    bad_enum.options = Some(pb::PlanOptions { switching: 99, ..Default::default() });
    let mut bad_gripper = cloud_request("gripper", 0, &good);
    bad_gripper.options = Some(pb::PlanOptions { grippers: vec![5], ..Default::default() });
    let mut bad_frame = cloud_request("frame", 0, &good);
    bad_frame.workspace = Some(pb::WorkspaceBox {
        min: Some(pb::Vec3 { x: -1.0, y: -1.0, z: 0.0 }),
        max: Some(pb::Vec3 { x: 1.0, y: 1.0, z: 2.0 }),
        frame: 12,
    });
    let mut learned = cloud_request("learned", 0, &good);
    learned.options = Some(pb::PlanOptions { switching: pb::SwitchingPolicy::Learned as i32, ..Default::default() });
    // 60 000 points (720 kB) fit the 1 MiB message limit but not the 50 000-point limit.
    let too_many = cloud_request("many", 0, &vec![[0.0, 0.0, 0.5]; 60_000]);
    // 100 000 points (1.2 MB) exceed the 1 MiB message limit.
    let too_big = cloud_request("big", 0, &vec![[0.0, 0.0, 0.5]; 100_000]);
    let long_id = cloud_request(&"x".repeat(config.limits.max_frame_id_bytes + 1), 0, &good);
    // A depth image over the pixel limit: the size is refused before its bytes are read.
    let too_many_pixels = depth_request(64, 37, 64 * 37 * 2, 600.0);
    let no_intrinsics = {
        let mut r = depth_request(64, 36, 64 * 36 * 2, 600.0);
        if let Some(pb::plan_request::Input::Depth(d)) = &mut r.input {
            d.intrinsics = None;
        }
        r
    };
    let nan_cx = {
        let mut r = depth_request(64, 36, 64 * 36 * 2, 600.0);
        if let Some(pb::plan_request::Input::Depth(d)) = &mut r.input
            && let Some(k) = &mut d.intrinsics
        {
            k.cx = f32::NAN;
        }
        r
    };
    let inf_cy = {
        let mut r = depth_request(64, 36, 64 * 36 * 2, 600.0);
        if let Some(pb::plan_request::Input::Depth(d)) = &mut r.input
            && let Some(k) = &mut d.intrinsics
        {
            k.cy = f32::INFINITY;
        }
        r
    };
    let mut nan_pose = cloud_request("pose", 0, &good);
    nan_pose.camera_to_base = Some(pb::Pose {
        translation: Some(pb::Vec3 { x: f32::NAN, y: 0.0, z: 0.0 }),
        rotation: Some(pb::Quaternion { w: 1.0, x: 0.0, y: 0.0, z: 0.0 }),
    });
    let mut empty_ws = cloud_request("ws", 0, &good);
    empty_ws.workspace = Some(pb::WorkspaceBox {
        min: Some(pb::Vec3 { x: 0.1, y: -1.0, z: 0.0 }),
        max: Some(pb::Vec3 { x: 0.1, y: 1.0, z: 2.0 }),
        frame: pb::Frame::Camera as i32,
    });
    let mut unspecified = cloud_request("unspecified", 0, &good);
    unspecified.options = Some(pb::PlanOptions { grippers: vec![pb::GripperType::Unspecified as i32], ..Default::default() });
    let mut negative_score = cloud_request("score", 0, &good);
    negative_score.options = Some(pb::PlanOptions { min_score: -0.5, ..Default::default() });
    // One coordinate with a flipped exponent bit: finite, and far outside any voxel grid.
    let mut flipped = good.clone();
    flipped[628][2] = f32::from_bits(flipped[628][2].to_bits() ^ (1 << 30));
    let flipped = cloud_request("flipped", 0, &flipped);
    let mut nan_score = cloud_request("score", 0, &good);
    nan_score.options = Some(pb::PlanOptions { min_score: f32::NAN, ..Default::default() });

    let cases: Vec<(&str, pb::PlanRequest, Code, &str)> = vec![
        ("empty cloud", cloud_request("empty", 0, &[]), Code::InvalidArgument, "cloud.xyz_le_f32"),
        ("NaN/Inf only", cloud_request("nan", 0, &nan), Code::InvalidArgument, "cloud.xyz_le_f32"),
        ("length not a multiple of 12", odd, Code::InvalidArgument, "multiple of 12"),
        ("no input", pb::PlanRequest::default(), Code::InvalidArgument, "input"),
        ("depth size mismatch", depth_request(64, 36, 100, 600.0), Code::InvalidArgument, "depth.depth_le_u16"),
        ("zero fx", depth_request(64, 36, 64 * 36 * 2, 0.0), Code::InvalidArgument, "depth.intrinsics.fx"),
        ("negative fx", depth_request(64, 36, 64 * 36 * 2, -1.0), Code::InvalidArgument, "depth.intrinsics.fx"),
        ("too many points", too_many, Code::ResourceExhausted, "cloud.xyz_le_f32"),
        ("message over the limit", too_big, Code::ResourceExhausted, "too large"),
        ("unknown switching enum", bad_enum, Code::InvalidArgument, "options.switching"),
        ("unknown gripper enum", bad_gripper, Code::InvalidArgument, "options.grippers[0]"),
        ("unknown frame enum", bad_frame, Code::InvalidArgument, "workspace.frame"),
        ("learned without selector", learned, Code::FailedPrecondition, "options.switching"),
        ("frame_id too long", long_id, Code::InvalidArgument, "frame_id"),
        ("depth over the pixel limit", too_many_pixels, Code::ResourceExhausted, "pixels exceed the limit"),
        ("depth without intrinsics", no_intrinsics, Code::InvalidArgument, "depth.intrinsics"),
        ("non-finite cx", nan_cx, Code::InvalidArgument, "depth.intrinsics.cx"),
        ("non-finite cy", inf_cy, Code::InvalidArgument, "depth.intrinsics.cy"),
        ("non-finite camera_to_base translation", nan_pose, Code::InvalidArgument, "camera_to_base.translation"),
        ("empty workspace", empty_ws, Code::InvalidArgument, "workspace"),
        ("unspecified gripper", unspecified, Code::InvalidArgument, "options.grippers[0]"),
        ("negative min_score", negative_score, Code::InvalidArgument, "options.min_score"),
        ("NaN min_score", nan_score, Code::InvalidArgument, "options.min_score"),
        ("a flipped exponent bit", flipped, Code::InvalidArgument, "finite point 628"),
    ];
    for (name, req, code, needle) in cases {
        let status = plan_status(&mut c, tonic::Request::new(req)).await;
        assert_eq!(status.code(), code, "{name}: {status:?}");
        assert!(status.message().contains(needle), "{name}: message {:?} lacks {needle:?}", status.message());
        // The server keeps serving after each.
        let info = c.get_model_info(pb::GetModelInfoRequest {}).await;
        assert!(info.is_ok(), "{name}: server stopped serving");
    }

    // A deadline already past when the frame arrives, sent by a client that leaves the
    // verdict to the server.
    let mut req = tonic::Request::new(cloud_request("late", 0, &good));
    req.set_timeout(Duration::from_nanos(1));
    let status = late_frame_status(server.addr, req).await;
    // The server answers DEADLINE_EXCEEDED: its transport's timeout layer at once (tonic's
    // CANCELLED "Timeout expired", rewritten), or the batcher for a frame already late.
    assert_eq!(status.code(), Code::DeadlineExceeded, "{status:?}");

    // And a good frame still plans.
    let mut s = c.plan(cloud_request("good", 0, &good)).await.unwrap().into_inner();
    let mut n = 0;
    while let Some(ev) = s.next().await {
        ev.unwrap();
        n += 1;
    }
    assert!(n >= 4);
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bad_frame_in_a_stream_gets_its_own_error_and_the_stream_goes_on() {
    let server = start_server(&test_config()).await;
    let mut c = client(server.addr).await;
    let good = scene_points(2_000, 9);
    let frames = vec![cloud_request("f0", 0, &good), cloud_request("f1", 1, &[]), cloud_request("f2", 2, &good)];
    let answers = plan_stream_all(&mut c, frames).await;
    let ids: Vec<(&str, u64)> = answers.iter().map(|a| (a.frame_id.as_str(), a.sequence)).collect();
    assert_eq!(ids, [("f0", 0), ("f1", 1), ("f2", 2)]);
    assert!(answers[0].error.is_none() && answers[2].error.is_none());
    let e = answers[1].error.as_ref().unwrap();
    assert_eq!(e.code, Code::InvalidArgument as i32);
    assert_eq!(e.field, "cloud.xyz_le_f32");
    assert!(answers[2].summary.is_some());
    server.shutdown().await.unwrap();
}

/// The analytic planner behind a test double: each batch takes `delay` longer, only the
/// `grippers` listed are advertised, and the id of every frame that reaches it is recorded.
struct Throttled {
    inner: Box<dyn multigrasp::planner::Planner>,
    delay: Duration,
    grippers: Vec<multigrasp_geometry::grasp::GripperKind>,
    planned: PlannedIds,
}

/// Frame ids in the order the planner saw them.
type PlannedIds = std::sync::Arc<std::sync::Mutex<Vec<String>>>;

impl multigrasp::planner::Planner for Throttled {
    fn info(&self) -> multigrasp::planner::PlannerInfo {
        multigrasp::planner::PlannerInfo { grippers: self.grippers.clone(), ..self.inner.info() }
    }

    fn plan_batch(
        &mut self,
        batch: &[multigrasp::planner::BatchItem<'_>],
    ) -> Vec<Result<multigrasp::plan::PlanOutcome, multigrasp::error::PlanError>> {
        std::thread::sleep(self.delay);
        self.planned.lock().unwrap().extend(batch.iter().map(|item| item.frame.frame_id.clone()));
        self.inner.plan_batch(batch)
    }
}

async fn throttled_server(
    delay: Duration,
    grippers: Vec<multigrasp_geometry::grasp::GripperKind>,
) -> (multigrasp::server::ServerHandle, PlannedIds) {
    let mut config = test_config();
    config.batcher.max_batch_size = 1;
    let inner = multigrasp::planner::build_planner(&config).expect("planner");
    let planned = PlannedIds::default();
    let planner = Throttled { inner, delay, grippers, planned: planned.clone() };
    let server = multigrasp::server::start(&config, Box::new(planner)).await.expect("server starts");
    (server, planned)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_gripper_the_planner_does_not_serve_is_a_failed_precondition() {
    use multigrasp_geometry::grasp::GripperKind;
    let (server, _) = throttled_server(Duration::ZERO, vec![GripperKind::Parallel]).await;
    let mut c = client(server.addr).await;
    let mut req = cloud_request("cup", 0, &scene_points(2_000, 5));
    req.options = Some(pb::PlanOptions { grippers: vec![pb::GripperType::Vacuum as i32], ..Default::default() });
    let status = plan_status(&mut c, tonic::Request::new(req)).await;
    assert_eq!(status.code(), Code::FailedPrecondition, "{status:?}");
    assert!(status.message().contains("options.grippers[0]") && status.message().contains("does not serve"), "{status:?}");
    server.shutdown().await.unwrap();
}

/// The server's own deadline handling, over gRPC: the client sends a deadline in
/// `grpc-timeout` but keeps no timer of its own ([`deadline_blind_client`]), so whatever
/// answers DEADLINE_EXCEEDED is the server. A frame queued behind a slow one cannot be
/// computed in time: the batcher refuses it before its deadline passes and it never reaches
/// the planner.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_server_answers_deadline_exceeded_for_a_frame_that_cannot_make_its_deadline() {
    use multigrasp_geometry::grasp::GripperKind;
    let delay = Duration::from_millis(1000);
    let (server, planned) = throttled_server(delay, GripperKind::ALL.to_vec()).await;
    let points = scene_points(2_000, 5);
    // One frame without a deadline teaches the batcher the compute time (≈ 1 s).
    let mut c = client(server.addr).await;
    let warm = plan_status_or_ok(&mut c, tonic::Request::new(cloud_request("warm", 0, &points))).await;
    assert!(warm.is_none(), "{warm:?}");
    // A slow frame occupies the worker; the next, with 1.5 s to go, would wait ≈ 0.9 s and
    // then need ≈ 1 s more.
    let mut busy = client(server.addr).await;
    let blocker = {
        let req = cloud_request("busy", 1, &points);
        tokio::spawn(async move { plan_status_or_ok(&mut busy, tonic::Request::new(req)).await })
    };
    tokio::time::sleep(Duration::from_millis(100)).await;
    let mut req = tonic::Request::new(cloud_request("late", 2, &points));
    req.set_timeout(Duration::from_millis(1500));
    let status = late_frame_status(server.addr, req).await;
    assert_eq!(status.code(), Code::DeadlineExceeded, "{status:?}");
    // The batcher's own answer, before the deadline (it names the queue), not the transport's
    // timeout layer at the deadline.
    assert!(status.message().contains("in the queue"), "{status:?}");
    assert!(blocker.await.unwrap().is_none(), "the slow frame is planned");
    assert_eq!(*planned.lock().unwrap(), ["warm", "busy"], "the late frame never reached the planner");
    server.shutdown().await.unwrap();
}

/// A frame admitted in time whose deadline passes while it is computed: the server ends the
/// streamed answer with DEADLINE_EXCEEDED at the deadline (not after the compute), and keeps
/// serving.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_deadline_that_passes_during_compute_is_deadline_exceeded_at_the_deadline() {
    use multigrasp_geometry::grasp::GripperKind;
    let delay = Duration::from_millis(1500);
    let (server, planned) = throttled_server(delay, GripperKind::ALL.to_vec()).await;
    let points = scene_points(2_000, 5);
    // No frame has been computed yet, so the batcher has no estimate and admits it.
    let mut req = tonic::Request::new(cloud_request("slow", 0, &points));
    req.set_timeout(Duration::from_millis(300));
    let sent = std::time::Instant::now();
    let status = late_frame_status(server.addr, req).await;
    let waited = sent.elapsed();
    assert_eq!(status.code(), Code::DeadlineExceeded, "{status:?}");
    assert!(status.message().contains("while the frame was being planned"), "{status:?}");
    assert!(waited < delay, "answered after {waited:?}, at the end of the compute rather than at the deadline");
    // The server keeps serving: the next frame plans once the slow one is done.
    let mut c = client(server.addr).await;
    assert!(plan_status_or_ok(&mut c, tonic::Request::new(cloud_request("next", 1, &points))).await.is_none());
    assert_eq!(*planned.lock().unwrap(), ["slow", "next"]);
    server.shutdown().await.unwrap();
}

/// `None` when the `Plan` call streams to its end, else its first error.
async fn plan_status_or_ok(c: &mut GraspPlannerClient<Channel>, req: tonic::Request<pb::PlanRequest>) -> Option<tonic::Status> {
    match c.plan(req).await {
        Err(s) => Some(s),
        Ok(resp) => {
            let mut s = resp.into_inner();
            while let Some(item) = s.next().await {
                if let Err(st) = item {
                    return Some(st);
                }
            }
            None
        }
    }
}
