//! Bounded, deterministic fuzzing of the planner client's inputs and the cell's reading of
//! planner answers: target strings (the client built on each), bearer-token files, and grasps
//! turned into robot picks. Entry points in `multigrasp_clients::fuzz_targets`, shared with the
//! libFuzzer targets in `fuzz/`.

use multigrasp_clients::fuzz_targets::{self as ft, seeds};
use multigrasp_geometry::fuzz_targets::{self as gft, CappedAlloc, Run};

#[global_allocator]
static ALLOC: CappedAlloc = CappedAlloc;

#[test]
fn fuzz_client_target() {
    let corpus = gft::load_corpus(&gft::corpus_dir("client_target"), seeds::client_target());
    // Each fixed target builds a client (and a runtime for it): fewer cases.
    gft::run("client_target", &corpus, Run { max_len: 512, ..Run::new(5_000, 0x544754) }, ft::client_target);
}

#[test]
fn fuzz_client_token() {
    let corpus = gft::load_corpus(&gft::corpus_dir("client_token"), seeds::client_token());
    gft::run("client_token", &corpus, Run { max_len: 4_096, ..Run::new(50_000, 0x544b4e) }, ft::client_token);
}

#[test]
fn fuzz_pick_candidates() {
    let corpus = gft::load_corpus(&gft::corpus_dir("pick_candidates"), seeds::pick_candidates());
    gft::run("pick_candidates", &corpus, Run::new(50_000, 0x504b43), ft::pick_candidates);
}

/// Writes the seeds to `fuzz/corpus/<target>/` for libFuzzer (run by hand with `--ignored`).
#[test]
#[ignore]
fn write_seed_corpus() {
    for (target, seeds) in
        [("client_target", seeds::client_target()), ("client_token", seeds::client_token()), ("pick_candidates", seeds::pick_candidates())]
    {
        gft::write_seed_corpus(target, &seeds).unwrap();
    }
}
