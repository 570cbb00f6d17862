//! Every bad input gets the right status, a message naming the field, and the server keeps
//! serving.

mod common;

use std::time::Duration;

use common::*;
use futures::StreamExt;
use multigrasp_proto::v1 as pb;
use multigrasp_proto::v1::grasp_planner_client::GraspPlannerClient;
use tonic::Code;
use tonic::transport::Channel;

/// First status of a `Plan` call: the call itself or the first stream item.
async fn plan_status(c: &mut GraspPlannerClient<Channel>, req: tonic::Request<pb::PlanRequest>) -> tonic::Status {
    match c.plan(req).await {
        Err(s) => s,
        Ok(resp) => {
            let mut s = resp.into_inner();
            loop {
                match s.next().await {
                    Some(Ok(_)) => continue,
                    Some(Err(st)) => return st,
                    None => panic!("the request succeeded"),
                }
            }
        }
    }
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
    ];
    for (name, req, code, needle) in cases {
        let status = plan_status(&mut c, tonic::Request::new(req)).await;
        assert_eq!(status.code(), code, "{name}: {status:?}");
        assert!(status.message().contains(needle), "{name}: message {:?} lacks {needle:?}", status.message());
        // The server keeps serving after each.
        let info = c.get_model_info(pb::GetModelInfoRequest {}).await;
        assert!(info.is_ok(), "{name}: server stopped serving");
    }

    // A deadline already past when the frame arrives.
    let mut req = tonic::Request::new(cloud_request("late", 0, &good));
    req.set_timeout(Duration::from_nanos(1));
    let status = plan_status(&mut c, req).await;
    // The server answers DEADLINE_EXCEEDED; tonic's client may give up first on its own
    // (CANCELLED "Timeout expired", raised locally), which is the same outcome for the cell.
    let local_expiry = status.code() == Code::Cancelled && status.message().contains("Timeout expired");
    assert!(status.code() == Code::DeadlineExceeded || local_expiry, "{status:?}");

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
