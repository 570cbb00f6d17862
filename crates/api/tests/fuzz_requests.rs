//! Bounded, deterministic fuzzing of the request path: protobuf bytes and structured
//! arbitrary requests through `frame_from_request`, and planner answers as a client decodes
//! them. Each outcome must be a frame that keeps the planners' invariants or a refusal naming
//! its field with a client-error code (`multigrasp_api::fuzz_targets`, shared with the
//! libFuzzer targets in `fuzz/`).

use multigrasp_api::fuzz_targets::{self as ft, seeds};
use multigrasp_api::v1 as pb;
use multigrasp_api::{Limits, RequestError, Served, frame_from_request};
use multigrasp_geometry::fuzz_targets::{self as gft, CappedAlloc, Mutator, Run};
use multigrasp_geometry::grasp::GripperKind;
use prost::Message;
use tonic::Code;

#[global_allocator]
static ALLOC: CappedAlloc = CappedAlloc;

/// Mutated cases per target (each validated under two limit sets and two planners).
const ITERATIONS: usize = 50_000;

#[test]
fn fuzz_plan_request_bytes() {
    let corpus = gft::load_corpus(&gft::corpus_dir("plan_request_bytes"), seeds::plan_request_bytes());
    gft::run("plan_request_bytes", &corpus, Run::new(ITERATIONS, 0x5052), ft::plan_request_bytes);
}

#[test]
fn fuzz_plan_request_structured() {
    let mut m = Mutator::new(0x5354);
    let generated = (0..64).map(|_| m.bytes(2_048)).collect();
    let corpus = gft::load_corpus(&gft::corpus_dir("plan_request_structured"), generated);
    gft::run("plan_request_structured", &corpus, Run::new(ITERATIONS, 0x5355), ft::plan_request_structured);
}

#[test]
fn fuzz_frame_plan_bytes() {
    let corpus = gft::load_corpus(&gft::corpus_dir("frame_plan_bytes"), seeds::frame_plan_bytes());
    gft::run("frame_plan_bytes", &corpus, Run::new(ITERATIONS, 0x4650), ft::frame_plan_bytes);
}

#[test]
fn fuzz_base_grasp() {
    let corpus = gft::load_corpus(&gft::corpus_dir("base_grasp"), seeds::base_grasp());
    gft::run("base_grasp", &corpus, Run::new(ITERATIONS, 0x4247), ft::base_grasp);
}

#[test]
fn the_seed_requests_are_valid() {
    let served = Served { planner: "t", grippers: &GripperKind::ALL, has_selector: true };
    for limits in ft::limit_sets() {
        for req in seeds::plan_requests() {
            let limits = Limits { min_points: 4, ..limits.clone() };
            let frame = frame_from_request(req.clone(), &limits, &served).unwrap_or_else(|e| panic!("{}: {e}", req.frame_id));
            ft::check_frame(&frame, &limits, &served);
        }
    }
}

fn refusal(req: pb::PlanRequest) -> RequestError {
    let served = Served { planner: "t", grippers: &GripperKind::ALL, has_selector: true };
    let mut result = None;
    let over = gft::with_alloc_limit(1 << 20, || result = Some(frame_from_request(req, &Limits::default(), &served)));
    assert_eq!(over, None, "allocated more than 1 MiB at once");
    let e = result.unwrap().expect_err("must be refused");
    ft::check_refusal(&e);
    e
}

/// Regression cases found by fuzzing the request path.
#[test]
fn regressions() {
    let base = || seeds::plan_requests().remove(3);
    // A cloud's camera of 65 536 × 65 536 pixels made the free-space check allocate a 16 GiB
    // z-buffer: refused with the depth image's pixel limit.
    let mut req = seeds::plan_requests().remove(1);
    if let Some(pb::plan_request::Input::Cloud(c)) = &mut req.input {
        (c.image_width, c.image_height) = (65_536, 65_536);
    }
    let e = refusal(req);
    assert_eq!((e.code(), e.field()), (Code::ResourceExhausted, "cloud.image_width"), "{e}");
    // A camera 1e30 m from the base passed, and a support plane moved into such a camera frame
    // got an infinite offset.
    let mut req = base();
    req.camera_to_base.as_mut().unwrap().translation = Some(pb::Vec3 { x: 0.0, y: 3e38, z: 0.6 });
    let e = refusal(req);
    assert_eq!((e.code(), e.field()), (Code::InvalidArgument, "camera_to_base.translation"), "{e}");
    let mut req = base();
    req.known_supports[0].offset = -3e38;
    let e = refusal(req);
    assert_eq!((e.code(), e.field()), (Code::InvalidArgument, "known_supports[0].offset"), "{e}");
    // Issue 26's finding: one finite but huge coordinate (a flipped exponent bit).
    let mut req = base();
    if let Some(pb::plan_request::Input::Cloud(c)) = &mut req.input {
        c.xyz_le_f32[8..12].copy_from_slice(&4.0e19f32.to_le_bytes());
    }
    let e = refusal(req);
    assert_eq!((e.code(), e.field()), (Code::InvalidArgument, "cloud.xyz_le_f32"), "{e}");
    assert!(e.to_string().contains("point 0"), "{e}");
    // A grasp at a finite 3e38 m under a rotated camera became an inf/NaN base-frame pose for
    // the robot; a NaN opening passed as the finger width. Both are refused by field now.
    let mut g = pb::Grasp::decode(&seeds::base_grasp()[0][1..]).unwrap();
    g.position = Some(pb::Vec3 { x: 3e38, y: 3e38, z: 3e38 });
    let camera = multigrasp_geometry::nalgebra::Isometry3::from_parts(
        multigrasp_geometry::nalgebra::Translation3::new(0.0, 0.0, 0.6),
        multigrasp_geometry::nalgebra::UnitQuaternion::from_euler_angles(2.5, 0.3, -0.7),
    );
    let e = multigrasp_api::pose::BaseGrasp::from_grasp(&g, &camera).unwrap_err();
    assert_eq!(e.field(), "grasp.position", "{e}");
    ft::base_grasp(&[[2u8].as_slice(), &g.encode_to_vec()].concat());
    let mut g = pb::Grasp::decode(&seeds::base_grasp()[0][1..]).unwrap();
    if let Some(pb::grasp::Params::Parallel(p)) = &mut g.params {
        p.width = f32::NAN;
    }
    let e = multigrasp_api::pose::BaseGrasp::from_grasp(&g, &camera).unwrap_err();
    assert_eq!(e.field(), "grasp.parallel.width", "{e}");
}

/// Writes the seeds to `fuzz/corpus/<target>/` for libFuzzer (run by hand with `--ignored`).
#[test]
#[ignore]
fn write_seed_corpus() {
    let mut m = Mutator::new(0x5354);
    for (target, seeds) in [
        ("plan_request_bytes", seeds::plan_request_bytes()),
        ("frame_plan_bytes", seeds::frame_plan_bytes()),
        ("base_grasp", seeds::base_grasp()),
        ("plan_request_structured", (0..4).map(|_| m.bytes(512)).collect()),
    ] {
        gft::write_seed_corpus(target, &seeds).unwrap();
    }
}

/// The structured generator reaches both sides: frames that validate and refusals of many
/// different fields (a generator that only ever failed the first check would test nothing).
#[test]
fn structured_requests_reach_valid_frames_and_many_refusals() {
    let served = Served { planner: "t", grippers: &GripperKind::ALL, has_selector: true };
    let limits = &ft::limit_sets()[1];
    let mut m = Mutator::new(0x5356);
    let (mut valid, mut fields) = (0, std::collections::BTreeMap::<String, usize>::new());
    for _ in 0..2_000 {
        let bytes = m.bytes(2_048);
        let req = ft::structured_request(&mut ft::ByteSource::new(&bytes));
        match frame_from_request(req, limits, &served) {
            Ok(_) => valid += 1,
            Err(e) => *fields.entry(e.field().split('[').next().unwrap_or_default().to_string()).or_default() += 1,
        }
    }
    eprintln!("{valid} valid of 2000; refusals by field: {fields:?}");
    assert!(valid >= 20, "{valid} valid frames of 2000");
    assert!(fields.len() >= 12, "refusals of only {} fields: {fields:?}", fields.len());
}
