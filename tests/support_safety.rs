//! The support and free-space guarantees on rendered views outside the training range:
//! cameras 0.35-1.5 m from the table at 0-60 degrees of tilt, a table that fills the frame,
//! both planners (the learned one with the embedded default model), requests converted by
//! the API layer exactly as the server converts them.

use multigrasp::config::Limits;
use multigrasp::frame::Frame;
use multigrasp::plan::{EventSink, PlanOutcome};
use multigrasp::planner::{AnalyticConfig, AnalyticPlanner, BatchItem, MultiGraspNetPlanner, MultiGraspNetPlannerConfig, Planner};
use multigrasp_api::frame_from_request;
use multigrasp_api::v1 as pb;
use multigrasp_geometry::depth::{DepthConfig, Intrinsics, depth_to_cloud};
use multigrasp_geometry::gripper::GripperGeometry;
use multigrasp_geometry::nalgebra::{Isometry3, Point3, Vector3};
use multigrasp_sim::camera::{CameraKind, CameraNoiseModel, look_at, render};
use multigrasp_sim::grasp_physics::ScenePoints;
use multigrasp_sim::objects::{Family, ObjectLibrary};
use multigrasp_sim::scene::{Scene, SceneConfig};

/// (distance m, tilt deg): the corners and middle of the range the training never saw.
const VIEWS: [(f32, f32); 9] =
    [(0.35, 0.0), (0.35, 30.0), (0.35, 60.0), (0.8, 0.0), (0.8, 45.0), (1.5, 0.0), (1.5, 30.0), (1.5, 60.0), (1.1, 60.0)];
const CAMERA: CameraKind = CameraKind::Realsense640x360;

fn camera_pose(distance: f32, tilt_deg: f32, azimuth: f32) -> Isometry3<f32> {
    let t = tilt_deg.to_radians();
    let eye = Point3::new(t.sin() * azimuth.cos(), t.sin() * azimuth.sin(), t.cos()) * distance;
    look_at(&eye, &Point3::origin(), azimuth + std::f32::consts::PI)
}

/// A table 6 m wide, so that it fills every view.
fn scene_config() -> SceneConfig {
    SceneConfig { table_half_extent: 3.0, min_objects: 1, max_objects: 3, ..SceneConfig::default() }
}

fn depth_request(scene: &Scene, pose: &Isometry3<f32>, seed: u64) -> pb::PlanRequest {
    let image = render(scene, CAMERA, pose, &CameraNoiseModel::default(), seed);
    let k = image.intrinsics;
    pb::PlanRequest {
        frame_id: format!("view-{seed}"),
        input: Some(pb::plan_request::Input::Depth(pb::DepthImage {
            width: k.width,
            height: k.height,
            depth_le_u16: image.depth_mm.iter().flat_map(|d| d.to_le_bytes()).collect(),
            intrinsics: Some(pb::CameraIntrinsics { fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy }),
            depth_scale: 1000.0,
        })),
        options: Some(pb::PlanOptions { max_grasps_per_gripper: 50, ..Default::default() }),
        ..Default::default()
    }
}

/// The same frame as a cloud, with or without the camera's intrinsics.
fn as_cloud(req: &pb::PlanRequest, with_intrinsics: bool) -> pb::PlanRequest {
    let Some(pb::plan_request::Input::Depth(d)) = &req.input else { panic!("a depth request") };
    let k = d.intrinsics.expect("intrinsics");
    let raw: Vec<u16> = d.depth_le_u16.chunks_exact(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
    let intrinsics = Intrinsics { width: d.width, height: d.height, fx: k.fx as f64, fy: k.fy as f64, cx: k.cx as f64, cy: k.cy as f64 };
    let config = DepthConfig { units_per_metre: 1000.0, ..DepthConfig::default() };
    let (points, _) = depth_to_cloud(&raw, &intrinsics, &config).expect("cloud").valid_points();
    let cloud = pb::PointCloud {
        xyz_le_f32: points.iter().flatten().flat_map(|v| v.to_le_bytes()).collect(),
        intrinsics: with_intrinsics.then_some(k),
        image_width: if with_intrinsics { d.width } else { 0 },
        image_height: if with_intrinsics { d.height } else { 0 },
    };
    pb::PlanRequest { input: Some(pb::plan_request::Input::Cloud(cloud)), ..req.clone() }
}

fn plan(planner: &mut dyn Planner, req: pb::PlanRequest) -> (Frame, PlanOutcome) {
    let frame = frame_from_request(req, &Limits::default(), &planner.info().served()).expect("a valid request");
    let sink = EventSink::disabled();
    let outcome = planner.plan_batch(&[BatchItem { frame: &frame, events: &sink }]).pop().expect("one result").expect("planned");
    (frame, outcome)
}

fn planners() -> Vec<Box<dyn Planner>> {
    vec![
        Box::new(AnalyticPlanner::new(AnalyticConfig::default(), 100)),
        Box::new(MultiGraspNetPlanner::new(MultiGraspNetPlannerConfig::default(), 100).expect("embedded model")),
    ]
}

/// Height above the true table (world z) of every sampled point of a returned grasp's
/// gripper, camera frame in; the lowest.
fn lowest_gripper_point(points: impl Iterator<Item = Vector3<f32>>, camera_to_world: &Isometry3<f32>) -> f32 {
    points.map(|p| (camera_to_world * Point3::from(p)).z).fold(f32::INFINITY, f32::min)
}

fn jaw_points(g: &multigrasp_geometry::grasp::ParallelGrasp) -> Vec<Vector3<f32>> {
    let jaw = GripperGeometry::default().jaw;
    let mut local = Vec::new();
    for f in jaw.fingers(g.width, g.depth) {
        f.sample(0.003, &mut local);
    }
    jaw.palm(g.width, g.depth).sample(0.003, &mut local);
    let r = g.rotation();
    local.into_iter().map(|l| g.center.coords + r * l).collect()
}

/// A grasp touches the support when a jaw part is more than this below the table or a cup
/// contact less than this above it, m (the server's gripper tolerance plus depth noise).
const TOUCH_M: f32 = 0.003;

#[test]
fn a_bare_table_gets_no_grasps_from_any_view() {
    let lib = ObjectLibrary::standard().expect("library");
    let scene = Scene::generate_with(&lib, &[], &scene_config(), 1).expect("scene");
    for mut planner in planners() {
        let name = planner.info().name;
        for (i, (distance, tilt)) in VIEWS.iter().enumerate() {
            let pose = camera_pose(*distance, *tilt, 0.7 * i as f32);
            let request = depth_request(&scene, &pose, i as u64);
            // Without switching too (the one-gripper policies and the evaluator ask for none):
            // a grasp must lie on an object, not on a few noisy pixels above the table.
            let mut unswitched = request.clone();
            unswitched.options.as_mut().expect("options").switching = pb::SwitchingPolicy::None as i32;
            for (switching, req) in [("default", request), ("none", unswitched)] {
                let (_, outcome) = plan(planner.as_mut(), req);
                assert!(
                    outcome.parallel.is_empty() && outcome.vacuum.is_empty(),
                    "{name} at {distance} m, {tilt} deg, switching {switching}: {} parallel, {} vacuum grasps on a bare table",
                    outcome.parallel.len(),
                    outcome.vacuum.len()
                );
                assert!(!outcome.safety.supports.is_empty(), "{name} at {distance} m, {tilt} deg: no support found");
            }
        }
    }
}

#[test]
fn grasps_on_boxes_cylinders_and_a_flat_pack_stay_off_the_table() {
    let lib = ObjectLibrary::standard().expect("library");
    let pick = |family: Family| lib.objects.iter().find(|o| o.family == family && o.material.porosity == 0.0).expect("object").id;
    let pack = pick(Family::FlatPack);
    let ids = [pick(Family::Box), pick(Family::Cylinder), pack];
    let scene = Scene::generate_with(&lib, &ids, &scene_config(), 3).expect("scene");
    // The object a contact lies on, as the evaluator assigns grasps to objects.
    let surface = ScenePoints::new(&scene);
    let owner_of = |p: &Point3<f32>| surface.nearest_object(p, 0.01);
    let pack_index = scene.objects.iter().position(|o| o.model.id == pack).expect("the pack is in the scene");
    for mut planner in planners() {
        let name = planner.info().name;
        let mut pack_cups = 0;
        let mut total = 0;
        for (i, (distance, tilt)) in VIEWS.iter().enumerate() {
            let pose = camera_pose(*distance, *tilt, 0.7 * i as f32);
            let (_, outcome) = plan(planner.as_mut(), depth_request(&scene, &pose, 100 + i as u64));
            for g in &outcome.parallel {
                let low = lowest_gripper_point(jaw_points(g).into_iter(), &pose);
                assert!(low > -TOUCH_M, "{name} at {distance} m, {tilt} deg: a jaw reaches {low} m into the table: {g:?}");
            }
            for g in &outcome.vacuum {
                let contact = pose * g.contact;
                assert!(contact.z > TOUCH_M, "{name} at {distance} m, {tilt} deg: a cup on the table at {contact}");
                if owner_of(&contact) == Some(pack_index) {
                    pack_cups += 1;
                }
            }
            total += outcome.parallel.len() + outcome.vacuum.len();
        }
        assert!(total > 0, "{name} planned nothing at all");
        if name == "analytic" {
            assert!(pack_cups > 0, "{name}: the 1 cm flat pack got no cup grasp in any view");
        }
    }
}

#[test]
fn a_depth_image_and_the_same_frame_as_a_cloud_give_the_same_plan() {
    let lib = ObjectLibrary::standard().expect("library");
    let pick = |family: Family| lib.objects.iter().find(|o| o.family == family).expect("object").id;
    let scene = Scene::generate_with(&lib, &[pick(Family::Box), pick(Family::Cylinder)], &scene_config(), 5).expect("scene");
    let mut rejected = 0;
    for mut planner in planners() {
        let name = planner.info().name;
        for (i, (distance, tilt)) in [(0.6f32, 20.0f32), (1.2, 50.0)].into_iter().enumerate() {
            let req = depth_request(&scene, &camera_pose(distance, tilt, 1.0 + i as f32), 200 + i as u64);
            let (_, depth) = plan(planner.as_mut(), req.clone());
            let (cloud_frame, cloud) = plan(planner.as_mut(), as_cloud(&req, true));
            assert!(cloud_frame.camera.is_some());
            assert_eq!(depth.parallel, cloud.parallel, "{name} at {distance} m, {tilt} deg");
            assert_eq!(depth.vacuum, cloud.vacuum, "{name} at {distance} m, {tilt} deg");
            assert_eq!(depth.safety, cloud.safety, "{name} at {distance} m, {tilt} deg");
            rejected += depth.safety.parallel.total() + depth.safety.vacuum.total();
            // Without intrinsics the grid is fitted to the cloud: the same supports, and
            // most grasps kept by one run are kept by the other.
            let (_, fitted) = plan(planner.as_mut(), as_cloud(&req, false));
            assert_eq!(fitted.safety.supports, depth.safety.supports);
            let kept_both = depth.parallel.iter().filter(|g| fitted.parallel.contains(g)).count();
            assert!(
                kept_both * 10 >= depth.parallel.len() * 7,
                "{name} at {distance} m, {tilt} deg: {kept_both} of {} parallel grasps kept with a fitted grid",
                depth.parallel.len()
            );
        }
    }
    assert!(rejected > 0, "the checks rejected nothing: the comparison shows nothing");
}

#[test]
fn known_supports_from_the_request_replace_the_fit() {
    let lib = ObjectLibrary::standard().expect("library");
    let scene = Scene::generate_with(&lib, &[], &scene_config(), 7).expect("scene");
    let pose = camera_pose(0.7, 30.0, 0.3);
    let mut req = depth_request(&scene, &pose, 300);
    // The robot base is the world frame; the table top is z = 0.
    let t = pose.translation.vector;
    let q = pose.rotation;
    req.camera_to_base = Some(pb::Pose {
        translation: Some(pb::Vec3 { x: t.x, y: t.y, z: t.z }),
        rotation: Some(pb::Quaternion { x: q.i, y: q.j, z: q.k, w: q.w }),
    });
    req.known_supports = vec![pb::SupportPlane { normal: Some(pb::Vec3 { x: 0.0, y: 0.0, z: 2.0 }), offset: 0.0 }];
    let mut planner = AnalyticPlanner::new(AnalyticConfig::default(), 100);
    let (frame, outcome) = plan(&mut planner, req.clone());
    assert_eq!(frame.known_supports.len(), 1);
    let given = &outcome.safety.supports;
    assert_eq!(given.source, multigrasp::postprocess::SupportSource::Given);
    // The camera is `distance` above the table along its normal... at 30 deg tilt, 0.7 m
    // from the origin: 0.7 cos 30 high.
    assert!((given.planes[0].plane.offset - 0.7 * 30f32.to_radians().cos()).abs() < 1e-3, "{given:?}");
    assert!(outcome.parallel.is_empty() && outcome.vacuum.is_empty());
    // A support whose normal points away from the camera is refused, naming the field.
    req.known_supports[0].normal = Some(pb::Vec3 { x: 0.0, y: 0.0, z: -1.0 });
    let err = frame_from_request(req.clone(), &Limits::default(), &planner.info().served()).expect_err("flipped normal");
    assert!(err.to_string().contains("known_supports[0]"), "{err}");
    req.camera_to_base = None;
    let err = frame_from_request(req, &Limits::default(), &planner.info().served()).expect_err("no camera_to_base");
    assert!(err.to_string().contains("known_supports"), "{err}");
}
