use super::*;
use crate::v1::plan_request::Input;

fn info(has_selector: bool) -> Served<'static> {
    Served { planner: "test", grippers: &GripperKind::ALL, has_selector }
}

fn limits() -> Limits {
    Limits { min_points: 2, max_points: 10, ..Limits::default() }
}

fn cloud(points: &[[f32; 3]]) -> pb::PlanRequest {
    pb::PlanRequest {
        frame_id: "f".into(),
        input: Some(Input::Cloud(pb::PointCloud {
            xyz_le_f32: points.iter().flatten().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        })),
        ..Default::default()
    }
}

fn err(req: pb::PlanRequest) -> RequestError {
    frame_from_request(req, &limits(), &info(false)).unwrap_err()
}

#[test]
fn non_finite_points_are_dropped_and_counted() {
    let f = frame_from_request(
        cloud(&[[0.0, 0.0, 0.5], [f32::NAN, 0.0, 0.5], [0.1, 0.0, f32::INFINITY], [0.1, 0.1, 0.5]]),
        &limits(),
        &info(false),
    )
    .unwrap();
    assert_eq!(f.points.len(), 2);
    assert_eq!((f.input_points, f.dropped_points), (4, 2));
}

#[test]
fn too_few_finite_points_name_the_field() {
    let e = err(cloud(&[[0.0, 0.0, 0.5], [f32::NAN, 0.0, 0.5]]));
    assert_eq!(e.field(), "cloud.xyz_le_f32");
    assert!(e.to_string().contains("1 dropped"), "{e}");
}

#[test]
fn byte_length_must_be_a_multiple_of_12() {
    let mut req = cloud(&[[0.0; 3], [1.0; 3]]);
    if let Some(Input::Cloud(c)) = &mut req.input {
        c.xyz_le_f32.pop();
    }
    let e = err(req);
    assert!(matches!(e, RequestError::InvalidArgument { .. }));
    assert!(e.to_string().contains("multiple of 12"), "{e}");
}

#[test]
fn empty_and_oversized_clouds() {
    assert!(err(cloud(&[])).to_string().contains("empty"));
    let big = vec![[0.0f32, 0.0, 0.5]; 11];
    assert!(matches!(err(cloud(&big)), RequestError::TooLarge { .. }));
}

fn depth(width: u32, height: u32, bytes: usize, fx: f32, scale: f32) -> pb::PlanRequest {
    pb::PlanRequest {
        input: Some(Input::Depth(pb::DepthImage {
            width,
            height,
            depth_le_u16: vec![0xE8, 0x03].into_iter().cycle().take(bytes).collect(),
            intrinsics: Some(pb::CameraIntrinsics { fx, fy: 100.0, cx: 1.0, cy: 1.0 }),
            depth_scale: scale,
        })),
        ..Default::default()
    }
}

#[test]
fn depth_image_validation() {
    let ok = frame_from_request(depth(2, 2, 8, 100.0, 1000.0), &limits(), &info(false)).unwrap();
    assert_eq!(ok.points.len(), 4);
    assert!((ok.points[0][2] - 1.0).abs() < 1e-6);
    assert_eq!(err(depth(2, 2, 6, 100.0, 1000.0)).field(), "depth.depth_le_u16");
    assert_eq!(err(depth(2, 2, 8, 0.0, 1000.0)).field(), "depth.intrinsics.fx");
    assert_eq!(err(depth(2, 2, 8, -5.0, 1000.0)).field(), "depth.intrinsics.fx");
    assert_eq!(err(depth(2, 2, 8, 100.0, 0.0)).field(), "depth.depth_scale");
    assert_eq!(err(depth(0, 2, 0, 100.0, 1000.0)).field(), "depth.width");
}

#[test]
fn unknown_enums_and_missing_selector() {
    let mut req = cloud(&[[0.0, 0.0, 0.5]; 3]);
    req.options = Some(pb::PlanOptions { switching: 42, ..Default::default() });
    assert_eq!(err(req.clone()).field(), "options.switching");
    req.options = Some(pb::PlanOptions { grippers: vec![7], ..Default::default() });
    assert_eq!(err(req.clone()).field(), "options.grippers[0]");
    req.options = Some(pb::PlanOptions { switching: pb::SwitchingPolicy::Learned as i32, ..Default::default() });
    assert!(matches!(err(req.clone()), RequestError::FailedPrecondition { .. }));
    assert!(frame_from_request(req, &limits(), &info(true)).is_ok());
}

#[test]
fn workspace_in_base_frame_needs_the_transform() {
    let mut req = cloud(&[[0.0, 0.0, 0.5]; 3]);
    req.workspace = Some(pb::WorkspaceBox {
        min: Some(pb::Vec3 { x: -1.0, y: -1.0, z: 0.0 }),
        max: Some(pb::Vec3 { x: 1.0, y: 1.0, z: 1.0 }),
        frame: pb::Frame::Base as i32,
    });
    assert_eq!(err(req.clone()).field(), "workspace.frame");
    req.camera_to_base = Some(pb::Pose {
        translation: Some(pb::Vec3 { x: 0.0, y: 0.0, z: 0.0 }),
        rotation: Some(pb::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 0.0 }),
    });
    assert_eq!(err(req).field(), "camera_to_base.rotation");
}

#[test]
fn approach_limits_are_validated_and_normalised() {
    let ok = [[0.0, 0.0, 0.5], [0.1, 0.0, 0.5], [0.0, 0.1, 0.5]];
    let with = |l: pb::ApproachLimit| {
        let mut req = cloud(&ok);
        req.options = Some(pb::PlanOptions { approach_limit: Some(l), ..Default::default() });
        req
    };
    let down = Some(pb::Vec3 { x: 0.0, y: 0.0, z: 2.0 });
    let frame = frame_from_request(
        with(pb::ApproachLimit { reference: down, parallel_max_angle: 0.5, vacuum_max_angle: 0.0 }),
        &limits(),
        &info(false),
    )
    .unwrap();
    let l = frame.options.approach_limit.unwrap();
    assert_eq!(l.reference, Vector3::z());
    assert_eq!((l.parallel_max_rad, l.vacuum_max_rad), (Some(0.5), None));
    let bad = |l: pb::ApproachLimit| err(with(l)).field().to_string();
    assert_eq!(
        bad(pb::ApproachLimit { reference: None, parallel_max_angle: 0.5, vacuum_max_angle: 0.0 }),
        "options.approach_limit.reference".to_string()
    );
    assert_eq!(
        bad(pb::ApproachLimit { reference: Some(pb::Vec3::default()), parallel_max_angle: 0.5, vacuum_max_angle: 0.0 }),
        "options.approach_limit.reference".to_string()
    );
    assert_eq!(
        bad(pb::ApproachLimit { reference: down, parallel_max_angle: 4.0, vacuum_max_angle: 0.0 }),
        "options.approach_limit.parallel_max_angle".to_string()
    );
    assert_eq!(
        bad(pb::ApproachLimit { reference: down, parallel_max_angle: 0.0, vacuum_max_angle: f32::NAN }),
        "options.approach_limit.vacuum_max_angle".to_string()
    );
}

#[test]
fn grasp_counts_are_capped_by_the_limit() {
    let mut req = cloud(&[[0.0, 0.0, 0.5]; 3]);
    let too_many = limits().max_grasps + 1;
    req.options = Some(pb::PlanOptions { max_grasps_per_gripper: too_many, ..Default::default() });
    assert_eq!(err(req.clone()).field(), "options.max_grasps_per_gripper");
    req.options = Some(pb::PlanOptions { max_grasps_per_object: too_many, ..Default::default() });
    assert_eq!(err(req.clone()).field(), "options.max_grasps_per_object");
    req.options = Some(pb::PlanOptions { max_grasps_per_object: 3, ..Default::default() });
    assert_eq!(frame_from_request(req.clone(), &limits(), &info(false)).unwrap().options.max_grasps_per_object, Some(3));
    req.options = Some(pb::PlanOptions::default());
    assert_eq!(frame_from_request(req, &limits(), &info(false)).unwrap().options.max_grasps_per_object, None);
}

#[test]
fn cloud_intrinsics_need_an_image_size_and_valid_focal_lengths() {
    let with = |k: Option<pb::CameraIntrinsics>, w: u32, h: u32| {
        let mut req = cloud(&[[0.0, 0.0, 0.5], [0.1, 0.0, 0.5]]);
        if let Some(Input::Cloud(c)) = &mut req.input {
            (c.intrinsics, c.image_width, c.image_height) = (k, w, h);
        }
        req
    };
    let k = pb::CameraIntrinsics { fx: 300.0, fy: 300.0, cx: 160.0, cy: 120.0 };
    let f = frame_from_request(with(Some(k), 320, 240), &limits(), &info(false)).unwrap();
    assert_eq!(f.camera.map(|c| (c.width, c.height, c.fx)), Some((320, 240, 300.0)));
    assert!(frame_from_request(with(None, 0, 0), &limits(), &info(false)).unwrap().camera.is_none());
    assert_eq!(err(with(Some(k), 0, 240)).field(), "cloud.image_width");
    assert_eq!(err(with(Some(k), 320, 0)).field(), "cloud.image_height");
    assert_eq!(err(with(None, 320, 240)).field(), "cloud.intrinsics");
    assert_eq!(err(with(Some(pb::CameraIntrinsics { fx: 0.0, ..k }), 320, 240)).field(), "cloud.intrinsics.fx");
    assert_eq!(err(with(Some(pb::CameraIntrinsics { cy: f32::NAN, ..k }), 320, 240)).field(), "cloud.intrinsics.cy");
}

#[test]
fn known_supports_are_checked_and_moved_into_the_camera_frame() {
    let support = |x: f32, y: f32, z: f32, offset: f32| pb::SupportPlane { normal: Some(pb::Vec3 { x, y, z }), offset };
    // The camera 0.7 m above the base origin, looking straight down (camera z = base -z).
    let camera_to_base = pb::Pose {
        translation: Some(pb::Vec3 { x: 0.0, y: 0.0, z: 0.7 }),
        rotation: Some(pb::Quaternion { x: 1.0, y: 0.0, z: 0.0, w: 0.0 }),
    };
    let mut req = cloud(&[[0.0, 0.0, 0.5], [0.1, 0.0, 0.5]]);
    req.camera_to_base = Some(camera_to_base);
    req.known_supports = vec![support(0.0, 0.0, 2.0, -0.1)];
    let f = frame_from_request(req.clone(), &limits(), &info(false)).unwrap();
    // The table z = 0.05 in the base is 0.65 m in front of the camera, facing it.
    let p = f.known_supports[0];
    assert!((p.normal - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-6 && (p.offset - 0.65).abs() < 1e-6, "{p:?}");
    assert!(p.distance(&[0.0, 0.0, 0.65]).abs() < 1e-6);
    req.known_supports = vec![support(0.0, 0.0, 0.0, 0.0)];
    assert_eq!(err(req.clone()).field(), "known_supports[0].normal");
    req.known_supports = vec![support(0.0, 0.0, 1.0, f32::NAN)];
    assert_eq!(err(req.clone()).field(), "known_supports[0].offset");
    req.known_supports = vec![support(0.0, 0.0, 1.0, 1e30)];
    assert_eq!(err(req.clone()).field(), "known_supports[0].offset");
    req.known_supports = vec![support(0.0, 0.0, 1.0, -0.9)];
    assert_eq!(err(req.clone()).field(), "known_supports[0]", "the camera is below a table at 0.9 m");
    req.known_supports = vec![support(0.0, 0.0, 1.0, 0.0); 9];
    assert_eq!(err(req.clone()).field(), "known_supports");
    req.known_supports = vec![support(0.0, 0.0, 1.0, 0.0)];
    req.camera_to_base = None;
    assert_eq!(err(req).field(), "known_supports");
}

#[test]
fn a_finite_but_absurd_coordinate_is_refused_by_name() {
    // A flipped exponent bit: finite, 1e30 m away.
    let e = err(cloud(&[[0.0, 0.0, 0.5], [0.1, 0.1, 0.5], [1e30, 0.0, 0.5]]));
    assert_eq!(e.field(), "cloud.xyz_le_f32");
    assert!(e.to_string().contains("finite point 2") && e.to_string().contains("limits.max_coordinate_m"), "{e}");
    assert!(matches!(e, RequestError::InvalidArgument { .. }), "{e:?}");
    // The limit itself is accepted.
    let edge = limits().max_coordinate_m;
    assert!(frame_from_request(cloud(&[[0.0, 0.0, 0.5], [edge, -edge, edge]]), &limits(), &info(false)).is_ok());
    // A focal length that puts a pixel beside the principal point 1000 km off the axis.
    let e = err(depth(2, 2, 8, 1e-6, 1000.0));
    assert_eq!(e.field(), "depth.depth_le_u16");
    assert!(e.to_string().contains("point from a valid pixel 0"), "{e}");
}
