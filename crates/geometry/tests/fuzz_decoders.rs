//! Bounded, deterministic fuzzing of the point-cloud readers (PLY, PCD in its three
//! encodings, NPY): the seed corpus under `fuzz/corpus/<target>/` and the generated seeds,
//! then thousands of fixed-seed mutations each. The same checks run unbounded as the
//! libFuzzer targets in `fuzz/` (`multigrasp_geometry::fuzz_targets`).

use multigrasp_geometry::GeometryError;
use multigrasp_geometry::fuzz_targets::{self as ft, CappedAlloc, Run, seeds};
use multigrasp_geometry::io::{read_npy, read_pcd, read_ply};

#[global_allocator]
static ALLOC: CappedAlloc = CappedAlloc;

/// Mutated cases per reader.
const ITERATIONS: usize = 50_000;

#[test]
fn fuzz_ply() {
    let corpus = ft::load_corpus(&ft::corpus_dir("ply"), seeds::ply());
    ft::run("ply", &corpus, Run::new(ITERATIONS, 0x504c59), ft::ply);
}

#[test]
fn fuzz_pcd() {
    let corpus = ft::load_corpus(&ft::corpus_dir("pcd"), seeds::pcd());
    ft::run("pcd", &corpus, Run::new(ITERATIONS, 0x504344), ft::pcd);
}

#[test]
fn fuzz_pcd_lzf() {
    let corpus = ft::load_corpus(&ft::corpus_dir("pcd_lzf"), seeds::pcd_lzf());
    // LZF legitimately expands a byte to 88: the allocation bound allows that much.
    ft::run("pcd_lzf", &corpus, Run { alloc_per_byte: Some(96), ..Run::new(ITERATIONS, 0x4c5a46) }, ft::pcd_lzf);
}

#[test]
fn fuzz_npy() {
    let corpus = ft::load_corpus(&ft::corpus_dir("npy"), seeds::npy());
    ft::run("npy", &corpus, Run::new(ITERATIONS, 0x4e5059), ft::npy);
}

/// 2^40: a count no file of this size can back.
const HUGE: u64 = 1 << 40;

/// A header claiming 2^40 points is refused with `CountExceedsData` naming the count, without
/// any large allocation.
fn refused(what: &str, read: impl FnOnce() -> multigrasp_geometry::Result<multigrasp_geometry::io::PointCloudData>) {
    let mut result = None;
    let over = ft::with_alloc_limit(1 << 20, || result = Some(read()));
    assert_eq!(over, None, "{what}: allocated more than 1 MiB at once");
    match result {
        Some(Err(e @ GeometryError::CountExceedsData { count, .. })) => {
            assert!(count >= HUGE, "{what}: {e}");
            assert!(e.to_string().contains(&count.to_string()), "{what}: {e}");
        }
        other => panic!("{what}: expected CountExceedsData, got {other:?}"),
    }
}

#[test]
fn headers_claiming_two_to_the_forty_points_are_refused_quickly() {
    for format in ["ascii", "binary_little_endian", "binary_big_endian"] {
        let ply = format!(
            "ply\nformat {format} 1.0\nelement vertex {HUGE}\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n"
        );
        refused(&format!("PLY {format}"), || read_ply(ply.as_bytes()));
        // A huge element before the vertices, too.
        let faces = format!(
            "ply\nformat {format} 1.0\nelement face {HUGE}\nproperty list uchar int vertex_indices\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n"
        );
        refused(&format!("PLY {format} faces"), || read_ply(faces.as_bytes()));
    }
    let pcd = |data: &str, counts: &str| {
        format!("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n{counts}\nDATA {data}\n1 2 3\n").into_bytes()
    };
    for data in ["ascii", "binary"] {
        refused(&format!("PCD {data}"), || read_pcd(&pcd(data, &format!("POINTS {HUGE}"))));
        refused(&format!("PCD {data} width × height"), || read_pcd(&pcd(data, "WIDTH 1048576\nHEIGHT 1048576")));
    }
    // binary_compressed: the sizes are u32 and must match POINTS × row size; a POINTS of 2^40
    // cannot, and a raw size that LZF cannot reach from the compressed bytes is refused too.
    let mut compressed = pcd("binary_compressed", &format!("POINTS {HUGE}"));
    compressed.truncate(compressed.len() - 6);
    compressed.extend_from_slice(&1u32.to_le_bytes());
    compressed.extend_from_slice(&u32::MAX.to_le_bytes());
    compressed.push(0);
    let over = ft::with_alloc_limit(1 << 20, || assert!(matches!(read_pcd(&compressed), Err(GeometryError::Parse { .. }))));
    assert_eq!(over, None);
    let npy = multigrasp_geometry::io::encode_npy::<f32>(&[0, 3], &[]).unwrap();
    let at = npy.windows(8).position(|w| w == b"(0, 3, )").unwrap();
    let mut npy = [&npy[..at], b"(1099511627776, 3)", &npy[at + 8..]].concat();
    // The length field says how long the (now longer) header is.
    let header_len = npy.len() - 10;
    npy[8..10].copy_from_slice(&(header_len as u16).to_le_bytes());
    refused("NPY", || read_npy(&npy));
}

/// Regression cases found by fuzzing (each was a hang, a panic or a huge allocation).
#[test]
fn regressions() {
    // PCD: a field of COUNT 0 made rows of no bytes, so POINTS 2^64 − 1 looped and allocated for
    // ever (binary), and a zero-count x/y/z column read past the row (index out of bounds).
    for bad in [
        "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 0 0 0\nPOINTS 18446744073709551615\nDATA binary\n",
        "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 0\nPOINTS 1\nDATA ascii\n1 2\n",
    ] {
        let over = ft::with_alloc_limit(1 << 20, || assert!(matches!(read_pcd(bad.as_bytes()), Err(GeometryError::Parse { .. })), "{bad}"));
        assert_eq!(over, None, "{bad}");
    }
    // PLY: an element without properties and a huge count looped for ever.
    let ply = "ply\nformat binary_little_endian 1.0\nelement nothing 18446744073709551615\nelement vertex 1\nproperty uchar x\nproperty uchar y\nproperty uchar z\nend_header\n\x01\x02\x03";
    assert_eq!(read_ply(ply.as_bytes()).unwrap().points, vec![[1.0, 2.0, 3.0]]);
    // LZF on its own: an uncompressed size of 4 GiB from one byte reserved that much before
    // reading a byte; now refused before any allocation.
    let over = ft::with_alloc_limit(1 << 20, || ft::pcd_lzf(&[[0xff; 4].as_slice(), &[0]].concat()));
    assert_eq!(over, None, "LZF reserved its announced size");
}

/// The hang watchdog: an input that takes longer than the case timeout fails the run at once,
/// naming the case, the run's seed and the input's size, instead of stalling the test.
#[test]
fn a_hanging_input_fails_the_run_by_name() {
    let corpus = vec![b"fine".to_vec(), b"hang".to_vec()];
    let run = Run { case_timeout: std::time::Duration::from_millis(300), ..Run::new(0, 0x4841) };
    let started = std::time::Instant::now();
    let result = std::panic::catch_unwind(|| {
        ft::run("watchdog", &corpus, run, |data| {
            if data == b"hang" {
                std::thread::sleep(std::time::Duration::from_secs(3));
            }
        })
    });
    let message = result.expect_err("the hang must fail the run");
    let message = message.downcast_ref::<String>().cloned().unwrap_or_default();
    assert!(started.elapsed() < std::time::Duration::from_secs(2), "the watchdog waited {:?}", started.elapsed());
    assert!(message.contains("case 1 (run seed 0x4841)") && message.contains("hang") && message.contains("(4 bytes)"), "{message}");
    // A panic in the worker still fails the run with its message.
    let result = std::panic::catch_unwind(|| ft::run("watchdog-panic", &corpus, Run::new(0, 1), |d| assert_ne!(d, b"hang", "boom")));
    let message = result.expect_err("a panic must fail the run");
    assert!(message.downcast_ref::<String>().is_some_and(|m| m.contains("case 1") && m.contains("boom")));
}

/// Writes the generated seeds to `fuzz/corpus/<target>/` for libFuzzer (run by hand:
/// `cargo test -p multigrasp-geometry --test fuzz_decoders -- --ignored write_seed_corpus`).
#[test]
#[ignore]
fn write_seed_corpus() {
    for (target, seeds) in [("ply", seeds::ply()), ("pcd", seeds::pcd()), ("npy", seeds::npy()), ("pcd_lzf", seeds::pcd_lzf())] {
        ft::write_seed_corpus(target, &seeds).unwrap();
    }
}
