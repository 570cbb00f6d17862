//! Bounded, deterministic fuzzing of the dataset files the trainer reads: grey PNG depth and
//! label images, and bit-packed collision labels (`multigrasp_sim::fuzz_targets`, shared with
//! the libFuzzer targets in `fuzz/`).

use multigrasp_geometry::fuzz_targets::{self as gft, CappedAlloc, Run};
use multigrasp_sim::fuzz_targets::{self as ft, seeds};

#[global_allocator]
static ALLOC: CappedAlloc = CappedAlloc;

#[test]
fn fuzz_dataset_png() {
    let corpus = gft::load_corpus(&gft::corpus_dir("dataset_png"), seeds::dataset_png());
    // Deflate expands a byte to at most ~1032: the image buffer may be that much larger.
    let run = Run { alloc_per_byte: Some(1_100), ..Run::new(30_000, 0x504e47) };
    gft::run("dataset_png", &corpus, run, ft::dataset_png);
}

#[test]
fn fuzz_dataset_packbits() {
    let corpus = gft::load_corpus(&gft::corpus_dir("dataset_packbits"), seeds::dataset_packbits());
    // Eight bools per packed byte.
    gft::run("dataset_packbits", &corpus, Run { alloc_per_byte: Some(64), ..Run::new(50_000, 0x504b42) }, ft::dataset_packbits);
}

/// Regression cases of the dataset readers.
#[test]
fn regressions() {
    // Collision labels whose last row was cut short indexed past it (a panic in the trainer).
    ft::dataset_packbits(&[&12u16.to_le_bytes()[..], &[0xff, 0xff, 0xff]].concat());
    // A PNG header claiming 2048 × 2048 16-bit pixels in 71 bytes had its 8 MiB image buffer
    // allocated (under the png crate's own 64 MiB limit) before a byte was decompressed: now
    // refused, since 71 bytes of deflate cannot hold it.
    let mut png = seeds::dataset_png().remove(3);
    png[16..24].copy_from_slice(&[0, 0, 8, 0, 0, 0, 8, 0]);
    ft::fix_png_crcs(&mut png);
    let mut result = None;
    let over = gft::with_alloc_limit(1 << 20, || result = Some(multigrasp_sim::io::decode_png_grey(&png)));
    assert_eq!(over, None, "allocated more than 1 MiB at once");
    let e = result.unwrap().expect_err("a huge header must be refused");
    assert!(e.contains("2048x2048"), "{e}");
}

/// Writes the seeds to `fuzz/corpus/<target>/` for libFuzzer (run by hand with `--ignored`).
#[test]
#[ignore]
fn write_seed_corpus() {
    for (target, seeds) in [("dataset_png", seeds::dataset_png()), ("dataset_packbits", seeds::dataset_packbits())] {
        gft::write_seed_corpus(target, &seeds).unwrap();
    }
}
