#![no_main]
// The checks live in `multigrasp_sim::fuzz_targets::dataset_packbits`, shared with the stable test
// crates/sim/tests/fuzz_dataset.rs.
libfuzzer_sys::fuzz_target!(|data: &[u8]| multigrasp_sim::fuzz_targets::dataset_packbits(data));
