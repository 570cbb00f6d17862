//! Bounded, deterministic fuzzing of the server's own decoders (the token file, the
//! `authorization` and `grpc-timeout` headers) and of the promise that a planner never fails
//! on a frame validation let through: structured arbitrary requests, validated, planned by the
//! analytic planner and the embedded MultiGraspNet. Entry points in
//! `multigrasp::fuzz_targets`, shared with the libFuzzer targets in `fuzz/`.

use multigrasp::fuzz_targets as ft;
use multigrasp::planner::{AnalyticConfig, AnalyticPlanner, MultiGraspNetPlanner, MultiGraspNetPlannerConfig, Planner};
use multigrasp_geometry::fuzz_targets::{self as gft, CappedAlloc, Mutator, Run};

#[global_allocator]
static ALLOC: CappedAlloc = CappedAlloc;

/// Mutated cases per header or file target.
const ITERATIONS: usize = 50_000;

fn texts(seeds: &[&str]) -> Vec<Vec<u8>> {
    seeds.iter().map(|s| s.as_bytes().to_vec()).collect()
}

#[test]
fn fuzz_auth_tokens() {
    let seeds = texts(&[
        "# name     roles       token\ncell-07    plan        9c1f0d3b2a8e4f6b7c5d\ndashboard  info        4e8a1c7f3b9d2e6a0c5b\nops        plan,info   7b3e9f1a5c0d8e2b6a4f\n",
        "a plan 0123456789abcdef; b info fedcba9876543210;",
        "x plan,info,plan 00000000000000000000 # repeated role\r\n\n\t  \n",
    ]);
    let corpus = gft::load_corpus(&gft::corpus_dir("auth_tokens"), seeds);
    gft::run("auth_tokens", &corpus, Run::new(ITERATIONS, 0x544f4b), ft::auth_tokens);
}

#[test]
fn fuzz_auth_header() {
    let seeds = texts(&["Bearer plan-token-0123456789", "bearer   ops-token-0123456789  ", "Basic dXNlcjpwYXNz", "Bearer "]);
    let corpus = gft::load_corpus(&gft::corpus_dir("auth_header"), seeds);
    gft::run("auth_header", &corpus, Run::new(ITERATIONS, 0x415548), ft::auth_header);
}

#[test]
fn fuzz_grpc_timeout() {
    let seeds = texts(&["100m", "2S", "99999999H", "5u", "1n", "5µ"]);
    let corpus = gft::load_corpus(&gft::corpus_dir("grpc_timeout"), seeds);
    gft::run("grpc_timeout", &corpus, Run::new(ITERATIONS, 0x544d4f), ft::grpc_timeout);
}

/// Structured requests that validate, planned: the analytic planner on many frames, the
/// embedded model (slower in a debug build) on fewer.
#[test]
fn validated_frames_never_fail_a_planner() {
    let mut planners: Vec<(Box<dyn Planner>, usize)> = vec![
        (Box::new(AnalyticPlanner::new(AnalyticConfig::default(), 4)), 48),
        (Box::new(MultiGraspNetPlanner::new(MultiGraspNetPlannerConfig::default(), 4).expect("embedded model")), 12),
    ];
    for (planner, frames) in &mut planners {
        let mut m = Mutator::new(0x504c4e);
        let mut planned = 0;
        for _ in 0..20_000 {
            if planned == *frames {
                break;
            }
            let bytes = m.bytes(2_048);
            if ft::plan_structured(planner.as_mut(), &bytes) {
                planned += 1;
            }
        }
        assert_eq!(planned, *frames, "{}: too few valid frames generated", planner.info().name);
    }
}
