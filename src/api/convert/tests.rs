use super::*;
use multigrasp_proto::v1::plan_request::Input;

fn info(has_selector: bool) -> PlannerInfo {
    PlannerInfo {
        name: "test".into(),
        version: "0".into(),
        parameter_count: 0,
        grippers: GripperKind::ALL.to_vec(),
        weights_sha256: None,
        has_selector,
        default_switching: SwitchingPolicy::ZScore,
        sample_points: 100,
        provenance: String::new(),
    }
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

fn err(req: pb::PlanRequest) -> PlanError {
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
    assert_eq!(e.field(), Some("cloud.xyz_le_f32"));
    assert!(e.to_string().contains("1 dropped"), "{e}");
}

#[test]
fn byte_length_must_be_a_multiple_of_12() {
    let mut req = cloud(&[[0.0; 3], [1.0; 3]]);
    if let Some(Input::Cloud(c)) = &mut req.input {
        c.xyz_le_f32.pop();
    }
    let e = err(req);
    assert!(matches!(e, PlanError::InvalidArgument { .. }));
    assert!(e.to_string().contains("multiple of 12"), "{e}");
}

#[test]
fn empty_and_oversized_clouds() {
    assert!(err(cloud(&[])).to_string().contains("empty"));
    let big = vec![[0.0f32, 0.0, 0.5]; 11];
    assert!(matches!(err(cloud(&big)), PlanError::TooLarge { .. }));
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
    assert_eq!(err(depth(2, 2, 6, 100.0, 1000.0)).field(), Some("depth.depth_le_u16"));
    assert_eq!(err(depth(2, 2, 8, 0.0, 1000.0)).field(), Some("depth.intrinsics.fx"));
    assert_eq!(err(depth(2, 2, 8, -5.0, 1000.0)).field(), Some("depth.intrinsics.fx"));
    assert_eq!(err(depth(2, 2, 8, 100.0, 0.0)).field(), Some("depth.depth_scale"));
    assert_eq!(err(depth(0, 2, 0, 100.0, 1000.0)).field(), Some("depth.width"));
}

#[test]
fn unknown_enums_and_missing_selector() {
    let mut req = cloud(&[[0.0, 0.0, 0.5]; 3]);
    req.options = Some(pb::PlanOptions { switching: 42, ..Default::default() });
    assert_eq!(err(req.clone()).field(), Some("options.switching"));
    req.options = Some(pb::PlanOptions { grippers: vec![7], ..Default::default() });
    assert_eq!(err(req.clone()).field(), Some("options.grippers[0]"));
    req.options = Some(pb::PlanOptions { switching: pb::SwitchingPolicy::Learned as i32, ..Default::default() });
    assert!(matches!(err(req.clone()), PlanError::FailedPrecondition { .. }));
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
    assert_eq!(err(req.clone()).field(), Some("workspace.frame"));
    req.camera_to_base = Some(pb::Pose {
        translation: Some(pb::Vec3 { x: 0.0, y: 0.0, z: 0.0 }),
        rotation: Some(pb::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 0.0 }),
    });
    assert_eq!(err(req).field(), Some("camera_to_base.rotation"));
}

#[test]
fn grasps_in_base_frame_follow_the_transform() {
    let g = ParallelGrasp {
        center: multigrasp_geometry::nalgebra::Point3::new(0.0, 0.0, 0.5),
        approach: Vector3::z(),
        angle: 0.0,
        width: 0.05,
        depth: 0.02,
        score: 1.0,
        object_id: Some(2),
    };
    let t = Isometry3::translation(0.1, 0.2, 0.3);
    let pb = parallel_to_wire(&g, Some(&t));
    let base = pb.pose_in_base.unwrap().translation.unwrap();
    assert!((base.x - 0.1).abs() < 1e-6 && (base.z - 0.8).abs() < 1e-6);
    assert_eq!(pb.object_id, 2);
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
    let frame = frame_from_request(with(pb::ApproachLimit { reference: down, parallel_max_angle: 0.5, vacuum_max_angle: 0.0 }), &limits(), &info(false)).unwrap();
    let l = frame.options.approach_limit.unwrap();
    assert_eq!(l.reference, Vector3::z());
    assert_eq!((l.parallel_max_rad, l.vacuum_max_rad), (Some(0.5), None));
    let bad = |l: pb::ApproachLimit| err(with(l)).field().map(str::to_string);
    assert_eq!(bad(pb::ApproachLimit { reference: None, parallel_max_angle: 0.5, vacuum_max_angle: 0.0 }), Some("options.approach_limit.reference".to_string()));
    assert_eq!(bad(pb::ApproachLimit { reference: Some(pb::Vec3::default()), parallel_max_angle: 0.5, vacuum_max_angle: 0.0 }), Some("options.approach_limit.reference".to_string()));
    assert_eq!(bad(pb::ApproachLimit { reference: down, parallel_max_angle: 4.0, vacuum_max_angle: 0.0 }), Some("options.approach_limit.parallel_max_angle".to_string()));
    assert_eq!(bad(pb::ApproachLimit { reference: down, parallel_max_angle: 0.0, vacuum_max_angle: f32::NAN }), Some("options.approach_limit.vacuum_max_angle".to_string()));
}

#[test]
fn grasp_counts_are_capped_by_the_limit() {
    let mut req = cloud(&[[0.0, 0.0, 0.5]; 3]);
    let too_many = limits().max_grasps + 1;
    req.options = Some(pb::PlanOptions { max_grasps_per_gripper: too_many, ..Default::default() });
    assert_eq!(err(req.clone()).field(), Some("options.max_grasps_per_gripper"));
    req.options = Some(pb::PlanOptions { max_grasps_per_object: too_many, ..Default::default() });
    assert_eq!(err(req.clone()).field(), Some("options.max_grasps_per_object"));
    req.options = Some(pb::PlanOptions { max_grasps_per_object: 3, ..Default::default() });
    assert_eq!(frame_from_request(req.clone(), &limits(), &info(false)).unwrap().options.max_grasps_per_object, Some(3));
    req.options = Some(pb::PlanOptions::default());
    assert_eq!(frame_from_request(req, &limits(), &info(false)).unwrap().options.max_grasps_per_object, None);
}
