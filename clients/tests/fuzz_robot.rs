//! Bounded, deterministic fuzzing of the robot protocol: request sequences served by the arm
//! server over a fresh simulated arm (the tool changer never lets go of a tool outside its
//! stand; every state sent is one the client reads back), and controller answers and error
//! statuses read the way `RemoteArm` reads them. Entry points in
//! `multigrasp_clients::arm_server::fuzz_targets`, shared with the libFuzzer targets in `fuzz/`.

use multigrasp_api::v1 as pb;
use multigrasp_clients::arm_server::fuzz_targets::{self as ft, encode_command, seeds};
use multigrasp_geometry::fuzz_targets::{self as gft, Run};
use prost::Message;

#[test]
fn fuzz_arm_commands() {
    let corpus = gft::load_corpus(&gft::corpus_dir("arm_commands"), seeds::arm_commands());
    // The simulated world allocates its own state: no per-input allocation bound here.
    let run = Run { max_len: 4_096, alloc_per_byte: None, ..Run::new(3_000, 0x41524d) };
    gft::run("arm_commands", &corpus, run, ft::arm_commands);
}

#[test]
fn fuzz_arm_responses() {
    let corpus = gft::load_corpus(&gft::corpus_dir("arm_responses"), seeds::arm_responses());
    gft::run("arm_responses", &corpus, Run { alloc_per_byte: None, ..Run::new(50_000, 0x525350) }, ft::arm_responses);
}

/// Regression cases of the protocol.
#[test]
fn regressions() {
    // A state with a NaN joint was accepted by the client as an angle.
    let state = pb::RobotState {
        joints: Some(pb::JointPositions { positions: vec![0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0] }),
        tcp: Some(pb::Pose {
            translation: Some(pb::Vec3 { x: 0.0, y: 0.0, z: 0.5 }),
            rotation: Some(pb::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
        }),
        tool_changer: Some(pb::ToolChangerStatus::default()),
        ..Default::default()
    };
    ft::arm_responses(&[[0u8].as_slice(), &state.encode_to_vec()].concat());
    // Unlocking with the tool in mid-air, then moving: refused, the tool stays locked on.
    let unlock_then_move = [encode_command(13, &[]), encode_command(4, &[]), encode_command(13, &[])].concat();
    ft::arm_commands(&unlock_then_move);
}

/// Writes the seeds to `fuzz/corpus/<target>/` for libFuzzer (run by hand with `--ignored`).
#[test]
#[ignore]
fn write_seed_corpus() {
    for (target, seeds) in [("arm_commands", seeds::arm_commands()), ("arm_responses", seeds::arm_responses())] {
        gft::write_seed_corpus(target, &seeds).unwrap();
    }
}
