//! Fuzzing entry points of the API layer, shared by the bounded stable tests
//! (`crates/api/tests/fuzz_requests.rs`) and the libFuzzer targets under `fuzz/`.
//!
//! The property of the request path: every outcome of [`frame_from_request`] is either a
//! frame that keeps the invariants a planner relies on (checked by [`check_frame`]) or a
//! [`RequestError`] naming its field with INVALID_ARGUMENT, FAILED_PRECONDITION or
//! RESOURCE_EXHAUSTED: never something that would make a planner answer INTERNAL.

use multigrasp_geometry::grasp::GripperKind;
use prost::Message;
use tonic::Code;

use crate::frame::Frame;
use crate::v1 as pb;
use crate::{Limits, RequestError, Served, frame_from_request};

/// Largest |voxel index| the model's packed coordinate key holds, and its finest voxel, m
/// (`multigrasp_geometry::voxel`): every accepted coordinate must fit at that voxel size.
const VOXEL_COORD_LIMIT: f32 = 32_767.0;
const FINEST_VOXEL_M: f32 = 0.005;

/// The limit sets requests are validated under: the server's defaults, and small ones that
/// let short fuzzed inputs through to the checks after the size limits.
pub fn limit_sets() -> [Limits; 2] {
    [Limits::default(), Limits { min_points: 4, max_points: 4_096, max_depth_pixels: 4_096, ..Limits::default() }]
}

/// What planners serve: both grippers with a selector head, and one gripper without.
const SERVED: [Served<'static>; 2] = [
    Served { planner: "fuzz-both", grippers: &GripperKind::ALL, has_selector: true },
    Served { planner: "fuzz-parallel", grippers: &[GripperKind::Parallel], has_selector: false },
];

/// Arbitrary protobuf bytes as a `PlanRequest` (and the other request the service takes)
/// through validation. Undecodable bytes are refused by tonic before validation.
pub fn plan_request_bytes(data: &[u8]) {
    let _ = pb::GetModelInfoRequest::decode(data);
    if let Ok(req) = pb::PlanRequest::decode(data) {
        check_request(&req);
    }
}

/// A structured request built from `data` (huge, negative and non-finite values, sizes that
/// disagree, absurd intrinsics and poses, deep workspaces, empty fields) through validation.
pub fn plan_request_structured(data: &[u8]) {
    check_request(&structured_request(&mut ByteSource::new(data)));
}

/// Validates `req` under every limit set and served planner and checks each outcome.
pub fn check_request(req: &pb::PlanRequest) {
    for limits in limit_sets() {
        for served in &SERVED {
            match frame_from_request(req.clone(), &limits, served) {
                Ok(frame) => check_frame(&frame, &limits, served),
                Err(e) => check_refusal(&e),
            }
        }
    }
}

/// A refusal names its field and carries a client-error code.
pub fn check_refusal(e: &RequestError) {
    assert!(!e.field().is_empty(), "refusal without a field: {e:?}");
    assert!(
        matches!(e.code(), Code::InvalidArgument | Code::FailedPrecondition | Code::ResourceExhausted),
        "refusal with code {:?}: {e}",
        e.code()
    );
    let status = tonic::Status::from(e.clone());
    assert!(status.message().starts_with(e.field()), "status message does not lead with the field: {}", status.message());
}

fn finite3(v: &[f32]) -> bool {
    v.iter().all(|c| c.is_finite())
}

/// The invariants of a validated frame that planners rely on.
pub fn check_frame(f: &Frame, limits: &Limits, served: &Served<'_>) {
    assert!(f.frame_id.len() <= limits.max_frame_id_bytes);
    assert!(f.points.len() >= limits.min_points as usize && !f.points.is_empty(), "{} points accepted", f.points.len());
    assert!(f.input_points as u64 <= (limits.max_points as u64).max(limits.max_depth_pixels), "{} points over the limits", f.input_points);
    assert_eq!(f.dropped_points, f.input_points - f.points.len(), "dropped count");
    let voxel_range = VOXEL_COORD_LIMIT * FINEST_VOXEL_M;
    for (i, p) in f.points.iter().enumerate() {
        assert!(finite3(p), "point {i} {p:?} is not finite");
        assert!(p.iter().all(|v| v.abs() <= limits.max_coordinate_m && v.abs() < voxel_range), "point {i} {p:?} is out of range");
    }
    if let Some(c) = &f.camera {
        assert!(c.width > 0 && c.height > 0, "camera {c:?}");
        assert!(c.fx.is_finite() && c.fx > 0.0 && c.fy.is_finite() && c.fy > 0.0 && c.cx.is_finite() && c.cy.is_finite(), "camera {c:?}");
        assert!(c.width as u64 * c.height as u64 <= limits.max_depth_pixels, "camera image {}x{} over the pixel limit", c.width, c.height);
    }
    if let Some(t) = &f.camera_to_base {
        assert!(finite3(t.translation.vector.as_slice()), "camera_to_base {t:?}");
        assert!(t.translation.vector.iter().all(|v| v.abs() <= limits.max_coordinate_m), "camera_to_base translation {t:?}");
        let q = t.rotation.coords;
        assert!(finite3(q.as_slice()) && (q.norm() - 1.0).abs() < 1e-3, "camera_to_base rotation {q:?}");
    }
    for (i, s) in f.known_supports.iter().enumerate() {
        assert!(finite3(s.normal.as_slice()) && (s.normal.norm() - 1.0).abs() < 1e-3, "support {i} normal {:?}", s.normal);
        assert!(s.offset.is_finite() && s.offset > 0.0, "support {i} offset {}", s.offset);
    }
    if let Some(w) = &f.workspace {
        assert!(finite3(&w.bbox.min) && finite3(&w.bbox.max), "workspace {w:?}");
        assert!((0..3).all(|a| w.bbox.min[a] < w.bbox.max[a]), "workspace {w:?}");
    }
    let o = &f.options;
    assert!(o.max_grasps_per_gripper >= 1 && o.max_grasps_per_gripper <= limits.max_grasps as usize);
    assert!(o.max_grasps_per_object.is_none_or(|n| n >= 1 && n <= limits.max_grasps as usize));
    assert!(o.min_score.is_finite() && o.min_score >= 0.0);
    assert!(o.grippers.parallel || o.grippers.vacuum, "no gripper to plan for");
    if o.switching == Some(crate::frame::SwitchingPolicy::Learned) {
        assert!(served.has_selector);
    }
    if let Some(a) = &o.approach_limit {
        assert!(finite3(a.reference.as_slice()) && (a.reference.norm() - 1.0).abs() < 1e-3);
        for m in [a.parallel_max_rad, a.vacuum_max_rad].into_iter().flatten() {
            assert!(m > 0.0 && m <= std::f32::consts::PI);
        }
    }
}

/// Bytes from a FramePlan answer, decoded as a client does (`grasps`, `pose`): every grasp it
/// accepts is finite.
pub fn frame_plan_bytes(data: &[u8]) {
    let Ok(plan) = pb::FramePlan::decode(data) else {
        let _ = pb::PlanEvent::decode(data);
        return;
    };
    for g in plan.parallel_grasps.iter().chain(&plan.vacuum_grasps).chain(plan.recommended_pick.iter()) {
        if let Ok(p) = crate::grasps::parallel(g) {
            assert!(finite3(p.center.coords.as_slice()) && finite3(p.approach.as_slice()));
        }
        if let Ok(v) = crate::grasps::vacuum(g) {
            assert!(finite3(v.contact.coords.as_slice()) && finite3(v.normal.as_slice()));
        }
    }
    let identity = multigrasp_geometry::nalgebra::Isometry3::identity();
    if let Ok(picks) = crate::pose::ranked_picks_in_base(&plan, &identity) {
        for p in picks {
            assert!(finite3(p.pose.translation.vector.as_slice()) && finite3(p.pose.rotation.coords.as_slice()), "{p:?}");
        }
    }
}

/// Camera-to-base poses of the [`base_grasp`] target: none, an overhead camera (a half turn
/// about x, 0.6 m up), and a tilted one off to the side.
fn camera_poses() -> [multigrasp_geometry::nalgebra::Isometry3<f32>; 3] {
    use multigrasp_geometry::nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    [
        Isometry3::identity(),
        Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.6), UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI)),
        Isometry3::from_parts(Translation3::new(0.4, -0.3, 0.8), UnitQuaternion::from_euler_angles(2.5, 0.3, -0.7)),
    ]
}

/// One grasp of a planner answer (`Grasp` bytes after a selector byte picking the camera pose)
/// as a client turns it into a robot target (`pose::BaseGrasp::from_grasp`): a finite
/// base-frame pose with a unit rotation and a finite opening, or an error naming the field.
pub fn base_grasp(data: &[u8]) {
    let Some((&sel, body)) = data.split_first() else { return };
    let Ok(g) = pb::Grasp::decode(body) else { return };
    let camera = camera_poses()[sel as usize % 3];
    match crate::pose::BaseGrasp::from_grasp(&g, &camera) {
        Ok(b) => {
            let (t, q) = (b.pose.translation.vector, b.pose.rotation.coords);
            assert!(finite3(t.as_slice()) && q.iter().all(|v| v.is_finite()), "non-finite base pose {:?} from {g:?}", b.pose);
            assert!((q.norm() - 1.0).abs() < 1e-3, "rotation {q:?} is not unit");
            assert!(finite3(b.approach().as_slice()));
            assert!(b.width.is_none_or(f32::is_finite), "opening {:?} from {g:?}", b.width);
        }
        Err(e) => assert!(!e.field().is_empty() && !e.to_string().is_empty()),
    }
}

/// Reads choices from fuzz bytes, like `arbitrary::Unstructured`: zeros once they run out,
/// so every input (even an empty one) builds a request.
pub struct ByteSource<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> ByteSource<'a> {
    pub fn new(data: &'a [u8]) -> Self {
        ByteSource { data, pos: 0 }
    }

    pub fn byte(&mut self) -> u8 {
        let b = self.data.get(self.pos).copied().unwrap_or(0);
        self.pos += 1;
        b
    }

    pub fn u32(&mut self) -> u32 {
        u32::from_le_bytes([self.byte(), self.byte(), self.byte(), self.byte()])
    }

    pub fn u64(&mut self) -> u64 {
        ((self.u32() as u64) << 32) | self.u32() as u64
    }

    pub fn flag(&mut self) -> bool {
        self.byte() & 1 == 1
    }

    /// Below `n` (> 0).
    pub fn below(&mut self, n: usize) -> usize {
        let v = if n > 256 { self.u32() as usize } else { self.byte() as usize };
        v % n
    }

    pub fn pick<T: Copy>(&mut self, options: &[T]) -> T {
        options[self.below(options.len())]
    }

    /// Mostly a plausible value in `lo..hi`; sometimes an edge value or raw bits.
    pub fn f32_in(&mut self, lo: f32, hi: f32) -> f32 {
        match self.byte() % 48 {
            0 => self.pick(&[f32::NAN, f32::INFINITY, f32::NEG_INFINITY, f32::MAX, -f32::MAX, 1e-45, 0.0, -0.0, 1e30, -1e30, 200.0, -1.0]),
            1 => f32::from_bits(self.u32()),
            _ => lo + (hi - lo) * (self.byte() as f32 / 255.0),
        }
    }

    /// A count: mostly small, sometimes a limit's neighbour or huge.
    pub fn count(&mut self, typical: u32) -> u32 {
        match self.byte() % 16 {
            0 => self.pick(&[0, 1, 1024, 1025, 4096, 4097, 65_536, u32::MAX]),
            1 => self.u32(),
            _ => self.byte() as u32 % (typical + 1),
        }
    }

    fn vec3(&mut self, lo: f32, hi: f32) -> Option<pb::Vec3> {
        (!self.byte().is_multiple_of(32)).then(|| pb::Vec3 { x: self.f32_in(lo, hi), y: self.f32_in(lo, hi), z: self.f32_in(lo, hi) })
    }

    fn quaternion(&mut self) -> Option<pb::Quaternion> {
        (!self.byte().is_multiple_of(32)).then(|| pb::Quaternion {
            x: self.f32_in(-1.0, 1.0),
            y: self.f32_in(-1.0, 1.0),
            z: self.f32_in(-1.0, 1.0),
            w: self.f32_in(-1.0, 1.0),
        })
    }

    fn enum_value(&mut self, known: i32) -> i32 {
        match self.byte() % 16 {
            0 => self.u32() as i32,
            1 => 0,
            _ => 1 + self.below(known as usize) as i32,
        }
    }
}

/// A `PlanRequest` whose every field is chosen by `s`: mostly plausible, often wrong.
pub fn structured_request(s: &mut ByteSource<'_>) -> pb::PlanRequest {
    let frame_id = "f".repeat(match s.byte() % 32 {
        0 => 129,
        1 => 128,
        _ => s.below(16),
    });
    let camera_to_base = s.flag().then(|| pb::Pose { translation: s.vec3(-2.0, 2.0), rotation: s.quaternion() });
    let workspace = s.flag().then(|| pb::WorkspaceBox { min: s.vec3(-2.0, -0.1), max: s.vec3(0.1, 2.0), frame: s.enum_value(2) });
    let options = s.flag().then(|| pb::PlanOptions {
        grippers: (0..s.below(4).saturating_sub(1)).map(|_| s.enum_value(2)).collect(),
        max_grasps_per_gripper: s.count(50),
        max_grasps_per_object: s.count(10),
        switching: s.enum_value(3),
        min_score: s.f32_in(-0.5, 1.0),
        collision_check: s.flag().then(|| s.flag()),
        return_maps: s.flag(),
        approach_limit: s.flag().then(|| pb::ApproachLimit {
            reference: s.vec3(-1.0, 1.0),
            parallel_max_angle: s.f32_in(-0.5, 3.5),
            vacuum_max_angle: s.f32_in(-0.5, 3.5),
        }),
    });
    let supports = if s.byte().is_multiple_of(4) { s.count(2).min(12) } else { 0 };
    let known_supports = (0..supports).map(|_| pb::SupportPlane { normal: s.vec3(-1.0, 1.0), offset: s.f32_in(-1.0, 1.0) }).collect();
    let intrinsics = |s: &mut ByteSource<'_>| {
        (!s.byte().is_multiple_of(32)).then(|| pb::CameraIntrinsics {
            fx: s.f32_in(-10.0, 900.0),
            fy: s.f32_in(-10.0, 900.0),
            cx: s.f32_in(-10.0, 64.0),
            cy: s.f32_in(-10.0, 64.0),
        })
    };
    let input = match s.byte() % 16 {
        0 => None,
        1..=8 => {
            let n = s.count(160) as usize % 2_000;
            let mut xyz: Vec<u8> =
                (0..n).flat_map(|_| [s.f32_in(-0.3, 0.3), s.f32_in(-0.3, 0.3), s.f32_in(0.2, 1.2)]).flat_map(f32::to_le_bytes).collect();
            if s.byte().is_multiple_of(8) {
                let cut = s.below(12).min(xyz.len());
                xyz.truncate(xyz.len() - cut);
            }
            let sized = s.flag();
            Some(pb::plan_request::Input::Cloud(pb::PointCloud {
                xyz_le_f32: xyz,
                image_width: if sized { s.count(64) } else { 0 },
                image_height: if sized { s.count(48) } else { 0 },
                intrinsics: if sized || s.byte().is_multiple_of(8) { intrinsics(s) } else { None },
            }))
        }
        _ => {
            let (width, height) = (s.count(24), s.count(16));
            // The depth bytes usually match width × height, sometimes not.
            let pixels = (width as u64 * height as u64).min(8_192) as usize;
            let len = match s.byte() % 8 {
                0 => s.below(64),
                1 => pixels * 2 + 1,
                _ => pixels * 2,
            };
            let raw = s.pick(&[0u16, 1, 500, 800, 1200, 65_535]);
            let depth_le_u16 = (0..len).map(|i| if s.byte().is_multiple_of(4) { s.byte() } else { raw.to_le_bytes()[i % 2] }).collect();
            Some(pb::plan_request::Input::Depth(pb::DepthImage {
                width,
                height,
                depth_le_u16,
                intrinsics: intrinsics(s),
                depth_scale: s.f32_in(-1.0, 2000.0),
            }))
        }
    };
    pb::PlanRequest { frame_id, sequence: s.u64(), input, camera_to_base, workspace, options, known_supports }
}

/// Seed requests: valid ones of every input kind and option, as protobuf bytes.
pub mod seeds {
    use super::pb;
    use prost::Message;

    fn cloud(n: usize) -> Vec<u8> {
        (0..n)
            .flat_map(|i| {
                let (u, v) = ((i % 10) as f32 * 0.01, (i / 10) as f32 * 0.01);
                [u - 0.05, v - 0.05, 0.5 + 0.001 * (i % 7) as f32]
            })
            .flat_map(f32::to_le_bytes)
            .collect()
    }

    /// Valid requests: a plain cloud, a cloud with a camera, a depth image, and one with every
    /// option, a base-frame workspace and known supports.
    pub fn plan_requests() -> Vec<pb::PlanRequest> {
        let k = pb::CameraIntrinsics { fx: 60.0, fy: 60.0, cx: 8.0, cy: 6.0 };
        let pose = pb::Pose {
            translation: Some(pb::Vec3 { x: 0.0, y: 0.0, z: 0.6 }),
            rotation: Some(pb::Quaternion { x: 1.0, y: 0.0, z: 0.0, w: 0.0 }),
        };
        let plain = pb::PlanRequest {
            frame_id: "seed-cloud".into(),
            sequence: 1,
            input: Some(pb::plan_request::Input::Cloud(pb::PointCloud { xyz_le_f32: cloud(100), ..Default::default() })),
            ..Default::default()
        };
        let camera = pb::PlanRequest {
            frame_id: "seed-camera".into(),
            input: Some(pb::plan_request::Input::Cloud(pb::PointCloud {
                xyz_le_f32: cloud(80),
                image_width: 16,
                image_height: 12,
                intrinsics: Some(k),
            })),
            ..Default::default()
        };
        let depth = pb::PlanRequest {
            frame_id: "seed-depth".into(),
            input: Some(pb::plan_request::Input::Depth(pb::DepthImage {
                width: 16,
                height: 12,
                depth_le_u16: (0..16 * 12).flat_map(|i: u16| (500 + i).to_le_bytes()).collect(),
                intrinsics: Some(k),
                depth_scale: 1000.0,
            })),
            ..Default::default()
        };
        let full = pb::PlanRequest {
            frame_id: "seed-full".into(),
            sequence: 7,
            camera_to_base: Some(pose),
            workspace: Some(pb::WorkspaceBox {
                min: Some(pb::Vec3 { x: -0.5, y: -0.5, z: -0.05 }),
                max: Some(pb::Vec3 { x: 0.5, y: 0.5, z: 0.5 }),
                frame: pb::Frame::Base as i32,
            }),
            options: Some(pb::PlanOptions {
                grippers: vec![pb::GripperType::Parallel as i32, pb::GripperType::Vacuum as i32],
                max_grasps_per_gripper: 10,
                max_grasps_per_object: 2,
                switching: pb::SwitchingPolicy::Zscore as i32,
                min_score: 0.1,
                collision_check: Some(true),
                return_maps: true,
                approach_limit: Some(pb::ApproachLimit {
                    reference: Some(pb::Vec3 { x: 0.0, y: 0.0, z: 1.0 }),
                    parallel_max_angle: 1.0,
                    vacuum_max_angle: 0.5,
                }),
            }),
            known_supports: vec![pb::SupportPlane { normal: Some(pb::Vec3 { x: 0.0, y: 0.0, z: 1.0 }), offset: 0.0 }],
            ..plain.clone()
        };
        vec![plain, camera, depth, full]
    }

    pub fn plan_request_bytes() -> Vec<Vec<u8>> {
        plan_requests().iter().map(Message::encode_to_vec).collect()
    }

    /// Grasps as the server writes them, behind each camera-pose selector byte.
    pub fn base_grasp() -> Vec<Vec<u8>> {
        let frame_plan = pb::FramePlan::decode(frame_plan_bytes()[0].as_slice()).unwrap_or_default();
        let grasps = frame_plan.parallel_grasps.iter().chain(&frame_plan.vacuum_grasps);
        grasps.enumerate().map(|(i, g)| [vec![i as u8 + 1], g.encode_to_vec()].concat()).chain([vec![0]]).collect()
    }

    /// A FramePlan as the server writes one: grasps of both kinds and ranked picks.
    pub fn frame_plan_bytes() -> Vec<Vec<u8>> {
        use multigrasp_geometry::grasp::{ParallelGrasp, VacuumGrasp};
        use multigrasp_geometry::nalgebra::{Point3, Vector3};
        let p = ParallelGrasp {
            center: Point3::new(0.0, 0.0, 0.5),
            approach: Vector3::z(),
            angle: 0.3,
            width: 0.04,
            depth: 0.02,
            score: 0.9,
            object_id: Some(1),
        };
        let v = VacuumGrasp { contact: Point3::new(0.1, 0.0, 0.5), normal: -Vector3::z(), score: 0.8, object_id: None };
        let (pw, vw) = (crate::grasps::parallel_to_wire(&p, None), crate::grasps::vacuum_to_wire(&v, None));
        let plan = pb::FramePlan {
            frame_id: "seed".into(),
            parallel_grasps: vec![pw],
            vacuum_grasps: vec![vw],
            recommended_pick: Some(pw),
            switching: Some(pb::SwitchingResult { ranked_picks: vec![pw, vw], ..Default::default() }),
            ..Default::default()
        };
        vec![plan.encode_to_vec()]
    }
}
