#![no_main]
// The checks live in `multigrasp_geometry::fuzz_targets::pcd_lzf`, shared with the stable test
// crates/geometry/tests/fuzz_decoders.rs.
libfuzzer_sys::fuzz_target!(|data: &[u8]| multigrasp_geometry::fuzz_targets::pcd_lzf(data));
