#![no_main]
// The checks live in `multigrasp_api::fuzz_targets::base_grasp`, shared with the stable test
// crates/api/tests/fuzz_requests.rs.
libfuzzer_sys::fuzz_target!(|data: &[u8]| multigrasp_api::fuzz_targets::base_grasp(data));
