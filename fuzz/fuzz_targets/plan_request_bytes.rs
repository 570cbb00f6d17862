#![no_main]
// The checks live in `multigrasp_api::fuzz_targets::plan_request_bytes`, shared with the stable test
// crates/api/tests/fuzz_requests.rs.
libfuzzer_sys::fuzz_target!(|data: &[u8]| multigrasp_api::fuzz_targets::plan_request_bytes(data));
