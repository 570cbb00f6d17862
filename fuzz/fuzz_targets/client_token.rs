#![no_main]
// The checks live in `multigrasp_clients::fuzz_targets::client_token`, shared with the stable test
// clients/tests/fuzz_client.rs.
libfuzzer_sys::fuzz_target!(|data: &[u8]| multigrasp_clients::fuzz_targets::client_token(data));
