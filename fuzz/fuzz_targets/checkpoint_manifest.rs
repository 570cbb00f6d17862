#![no_main]
// The checks live in `multigrasp::fuzz_targets::checkpoint_manifest`, shared with the stable test
// tests/fuzz_server.rs.
libfuzzer_sys::fuzz_target!(|data: &[u8]| multigrasp::fuzz_targets::checkpoint_manifest(data));
