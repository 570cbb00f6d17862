//! Bounded, deterministic fuzzing of the server's own decoders (the token file, the
//! `authorization` and `grpc-timeout` headers, the configuration file, the checkpoint's
//! safetensors weights and JSON manifest), of `PlanStream` request streams through the service,
//! and of the promise that a planner never fails on a frame validation let through: structured
//! arbitrary requests, validated, planned by the analytic planner and the embedded
//! MultiGraspNet. Entry points in `multigrasp::fuzz_targets`, shared with the libFuzzer targets
//! in `fuzz/`.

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

#[test]
fn fuzz_server_config() {
    let corpus = gft::load_corpus(&gft::corpus_dir("server_config"), ft::seeds::server_config());
    gft::run("server_config", &corpus, Run { max_len: 1 << 14, ..Run::new(4_000, 0x434647) }, ft::server_config);
}

#[test]
fn fuzz_checkpoint_safetensors() {
    let corpus = gft::load_corpus(&gft::corpus_dir("checkpoint_safetensors"), ft::seeds::checkpoint_safetensors());
    gft::run("checkpoint_safetensors", &corpus, Run::new(ITERATIONS, 0x5354), ft::checkpoint_safetensors);
}

#[test]
fn fuzz_checkpoint_manifest() {
    let corpus = gft::load_corpus(&gft::corpus_dir("checkpoint_manifest"), ft::seeds::checkpoint_manifest());
    // A manifest that validates builds the whole network from the embedded weights (megabytes):
    // no per-input allocation bound here.
    let run = Run { max_len: 1 << 13, alloc_per_byte: None, ..Run::new(1_500, 0x4d4e46) };
    gft::run("checkpoint_manifest", &corpus, run, ft::checkpoint_manifest);
}

#[test]
fn fuzz_plan_stream() {
    let mut m = Mutator::new(0x5053);
    let generated = (0..16).map(|_| m.bytes(4_096)).collect();
    let corpus = gft::load_corpus(&gft::corpus_dir("plan_stream"), generated);
    // The transport buffers the body and reserves each message's declared length up to the
    // server's message limit (tonic, checked against that limit first): no per-input bound
    // here; the request decoders' own bounds are the plan_request targets'.
    let run = Run { max_len: 1 << 13, alloc_per_byte: None, ..Run::new(1_000, 0x505354) };
    gft::run("plan_stream", &corpus, run, ft::plan_stream);
}

/// The seeds reach past the parsers: every configuration seed loads, every manifest seed fits
/// the embedded weights, every weights seed reads (a seed that failed to parse would leave its
/// target testing only the parser's refusals).
#[test]
fn the_config_and_checkpoint_seeds_load() {
    for (i, text) in ft::seeds::server_config().iter().enumerate() {
        let text = std::str::from_utf8(text).unwrap();
        multigrasp::Config::from_toml_str(text).unwrap_or_else(|e| panic!("config seed {i}: {e}\n{text}"));
    }
    let (state, _) = multigrasp_model::checkpoint::from_safetensors(multigrasp::planner::DEFAULT_WEIGHTS).unwrap();
    for (i, json) in ft::seeds::checkpoint_manifest().iter().enumerate() {
        let m: multigrasp_model::checkpoint::Manifest = serde_json::from_slice(json).unwrap_or_else(|e| panic!("manifest seed {i}: {e}"));
        multigrasp_model::checkpoint::check_complete(&m.config, &state).unwrap_or_else(|e| panic!("manifest seed {i}: {e}"));
    }
    for (i, st) in ft::seeds::checkpoint_safetensors().iter().enumerate() {
        multigrasp_model::checkpoint::from_safetensors(st).unwrap_or_else(|e| panic!("weights seed {i}: {e}"));
    }
}

/// Writes the seeds of the configuration, checkpoint and stream targets to
/// `fuzz/corpus/<target>/` for libFuzzer (run by hand with `--ignored`).
#[test]
#[ignore]
fn write_seed_corpus() {
    let mut m = Mutator::new(0x5053);
    for (target, seeds) in [
        ("server_config", ft::seeds::server_config()),
        ("checkpoint_safetensors", ft::seeds::checkpoint_safetensors()),
        ("checkpoint_manifest", ft::seeds::checkpoint_manifest()),
        ("plan_stream", (0..4).map(|_| m.bytes(1_024)).collect()),
    ] {
        gft::write_seed_corpus(target, &seeds).unwrap();
    }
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

/// Regression cases of the configuration file: each loaded, then failed every frame of the
/// analytic planner as INTERNAL (or, for 2^32 RANSAC iterations, stalled it); each is now
/// refused at load by its dotted key.
#[test]
fn config_regressions() {
    let base = String::from_utf8(ft::seeds::server_config().remove(2)).unwrap();
    for (section, key, value) in [
        ("[planner.analytic]", "normal_radius_m", "0"),
        ("[planner.analytic]", "normal_radius_m", "1e-30"),
        ("[planner.analytic]", "sample_points", "0"),
        ("[planner.analytic.instances]", "tolerance_m", "0"),
        ("[planner.analytic.instances]", "tolerance_m", "nan"),
        ("[planner.analytic.parallel]", "seeds", "0"),
        ("[planner.analytic.postprocess.support.fit]", "iterations", "4294967296"),
    ] {
        let at = base.find(section).unwrap() + section.len();
        let line = base[at..].find(&format!("\n{key} = ")).unwrap() + at + 1;
        let end = base[line..].find('\n').unwrap() + line;
        let text = format!("{}{key} = {value}{}", &base[..line], &base[end..]);
        let e = multigrasp::Config::from_toml_str(&text).expect_err(&format!("{section} {key} = {value}"));
        let field = format!("{}.{key}", section.trim_matches(['[', ']']));
        assert!(e.to_string().contains(&field), "{key} = {value}: {e}");
        ft::server_config(text.as_bytes());
    }
}
