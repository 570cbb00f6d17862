#![no_main]
// The checks live in `multigrasp_clients::arm_server::fuzz_targets::arm_responses`, shared with the stable test
// clients/tests/fuzz_robot.rs.
libfuzzer_sys::fuzz_target!(|data: &[u8]| multigrasp_clients::arm_server::fuzz_targets::arm_responses(data));
