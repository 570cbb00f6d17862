//! Fuzzing entry points of the server crate, shared by the bounded stable tests
//! (`tests/fuzz_server.rs`) and the libFuzzer targets under `fuzz/`: the token file, the
//! `authorization` header, the `grpc-timeout` header, validated requests through a planner,
//! `PlanStream` request streams through the service, the configuration file, and the
//! checkpoint (safetensors weights and JSON manifest) that `--weights` loads.

use std::sync::{Arc, OnceLock};

use futures::StreamExt;
use multigrasp_api::fuzz_targets::{ByteSource, check_refusal, limit_sets, structured_request};
use multigrasp_api::v1 as pb;
use multigrasp_api::v1::grasp_planner_server::GraspPlanner;
use multigrasp_geometry::grasp::GripperKind;
use multigrasp_model::checkpoint::{self, Manifest};
use multigrasp_model::{ModelError, StateDict};
use prost::Message;
use tonic::Code;

use crate::api::PlannerService;
use crate::auth::{AuthError, TokenLoadError, TokenTable};
use crate::batcher::Batcher;
use crate::config::{BatcherConfig, Config, ConfigError, Limits};
use crate::error::PlanError;
use crate::frame::SwitchingPolicy;
use crate::plan::{EventSink, PlanOutcome, SafetyReport, StageTimings, Switching};
use crate::planner::{AnalyticPlanner, BatchItem, DEFAULT_WEIGHTS, Planner, PlannerInfo};

/// A token file (or variable) as text: loaded, or refused with a line-numbered error that
/// never echoes a secret.
pub fn auth_tokens(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let mut table = TokenTable::default();
    match table.add_text("fuzz", text, 8) {
        Ok(()) => {
            for (i, line) in text.lines().enumerate() {
                let content = line.split('#').next().unwrap_or_default();
                for entry in content.split(';') {
                    // Every loaded token authenticates as its own entry.
                    if let [name, _, secret] = entry.split_whitespace().collect::<Vec<_>>()[..] {
                        let found = table.authenticate(Some(format!("Bearer {secret}").as_bytes()));
                        assert!(found.is_ok_and(|e| e.name == name), "line {}: token of `{name}` does not authenticate", i + 1);
                    }
                }
            }
        }
        Err(e) => {
            assert!(matches!(e, TokenLoadError::Line { .. } | TokenLoadError::TooShort { .. } | TokenLoadError::Duplicate { .. }), "{e:?}");
            assert!(!e.to_string().is_empty());
        }
    }
}

/// An `authorization` header against a fixed table: one of the documented refusals.
pub fn auth_header(data: &[u8]) {
    let mut table = TokenTable::default();
    if table.add_text("fuzz", "cell plan plan-token-0123456789\nops plan,info ops-token-0123456789", 16).is_err() {
        panic!("the fixed table must load");
    }
    match table.authenticate(Some(data)) {
        Ok(e) => {
            let token = data.trim_ascii_end();
            assert!(token.ends_with(b"plan-token-0123456789") || token.ends_with(b"ops-token-0123456789"), "{e:?}");
        }
        Err(AuthError::Malformed(_) | AuthError::Unknown) => {}
        Err(e) => panic!("unexpected refusal {e:?}"),
    }
}

/// A `grpc-timeout` header value: at most 8 digits and a unit, else no deadline.
pub fn grpc_timeout(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Some(d) = crate::api::parse_grpc_timeout(text) {
        assert!(d.as_secs() <= 99_999_999 * 3600, "{text:?} gave {d:?}");
    }
}

/// A structured request (`multigrasp_api::fuzz_targets`), validated under the small limit
/// set and planned by `planner`: a planner must not fail on a frame validation let through
/// (INTERNAL); it may refuse it by name (e.g. too few points after the crop).
pub fn plan_structured(planner: &mut dyn Planner, data: &[u8]) -> bool {
    let req = structured_request(&mut ByteSource::new(data));
    let limits = &limit_sets()[1];
    let info = planner.info();
    let Ok(frame) = multigrasp_api::frame_from_request(req, limits, &info.served()) else { return false };
    let sink = EventSink::disabled();
    let results = planner.plan_batch(&[BatchItem { frame: &frame, events: &sink }]);
    assert_eq!(results.len(), 1);
    match &results[0] {
        Ok(outcome) => {
            for g in &outcome.parallel {
                assert!(g.center.coords.iter().chain(g.approach.iter()).all(|v| v.is_finite()), "{}: grasp {g:?}", info.name);
            }
            for g in &outcome.vacuum {
                assert!(g.contact.coords.iter().chain(g.normal.iter()).all(|v| v.is_finite()), "{}: grasp {g:?}", info.name);
            }
        }
        Err(PlanError::Request(e)) => multigrasp_api::fuzz_targets::check_refusal(e),
        Err(e) => panic!("{}: a validated frame ({} points) failed: {e}", info.name, frame.points.len()),
    }
    true
}

/// A server configuration file (TOML) as `serve --config` reads it: refused with a parse error
/// or a range error naming its dotted key, or a configuration whose every derived value the
/// server computes without panicking: its limits validate requests with client-error refusals
/// only, and its analytic planner plans the seed frames without failing (INTERNAL).
pub fn server_config(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let config = match Config::from_toml_str(text) {
        Ok(c) => c,
        Err(ConfigError::Parse(e)) => return assert!(!e.to_string().is_empty()),
        Err(ConfigError::Invalid { field, reason }) => return assert!(!field.is_empty() && !reason.is_empty(), "{field}: {reason}"),
    };
    assert!(config.validate().is_ok());
    let _ = (
        config.server.shutdown_grace(),
        config.server.tls.handshake_timeout(),
        config.batcher.max_queue_delay(),
        config.gripper_geometry(),
    );
    let planner = AnalyticPlanner::new(config.planner.analytic.clone(), config.limits.min_points as usize);
    let info = planner.info();
    for req in multigrasp_api::fuzz_targets::seeds::plan_requests() {
        let frame = match multigrasp_api::frame_from_request(req, &config.limits, &info.served()) {
            Ok(f) => f,
            Err(e) => {
                check_refusal(&e);
                continue;
            }
        };
        match planner.plan_frame(&frame, &EventSink::disabled()) {
            Ok(_) => {}
            Err(PlanError::Request(e)) => check_refusal(&e),
            Err(e) => panic!("a validated configuration's analytic planner failed a seed frame ({} points): {e}", frame.points.len()),
        }
    }
}

/// A weights file (safetensors) as `--weights` reads it: every float tensor as f32 values
/// matching its shape, or a typed checkpoint error.
pub fn checkpoint_safetensors(data: &[u8]) {
    match checkpoint::from_safetensors(data) {
        Ok((state, _skipped)) => {
            for (name, t) in state.iter() {
                let count = t.shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
                assert_eq!(count, Some(t.data.len()), "`{name}`: shape {:?} with {} values", t.shape, t.data.len());
            }
        }
        Err(e) => assert!(matches!(e, ModelError::Checkpoint(_)), "{e:?}"),
    }
}

/// The embedded default weights as a state dict, read once.
fn default_state() -> &'static StateDict {
    static STATE: OnceLock<StateDict> = OnceLock::new();
    STATE.get_or_init(|| match checkpoint::from_safetensors(DEFAULT_WEIGHTS) {
        Ok((state, _)) => state,
        Err(e) => panic!("the embedded weights do not load: {e}"),
    })
}

/// A checkpoint manifest (JSON) as the server reads it beside `--weights`: as written, over a
/// small weights file, it is refused with a typed error (its checksums cannot match); parsed and
/// with its checksums taken as matching, its configuration is validated and checked against the
/// embedded default weights, every parameter's shape, as `checkpoint::load_bytes` does: a typed
/// error or a fit, never a panic.
pub fn checkpoint_manifest(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let small = seeds::checkpoint_safetensors().swap_remove(0);
    match checkpoint::load_bytes(&small, text, "fuzz") {
        Ok((_, m)) => panic!("a manifest loaded over weights it does not describe: {m:?}"),
        Err(e) => assert!(!e.to_string().is_empty()),
    }
    let Ok(manifest) = serde_json::from_str::<Manifest>(text) else { return };
    if manifest.config.validate().is_err() {
        return;
    }
    match checkpoint::check_complete(&manifest.config, default_state()) {
        Ok(()) => {}
        Err(e) => assert!(
            matches!(
                e,
                ModelError::ShapeMismatch { .. }
                    | ModelError::MissingParameter(_)
                    | ModelError::Checkpoint(_)
                    | ModelError::InvalidConfig { .. }
            ),
            "{e:?}"
        ),
    }
}

/// A planner double for the stream target: answers every frame at once, and refuses by name
/// each frame whose sequence number is 3 mod 5 (as a planner refuses a frame it cannot plan).
struct EchoPlanner;

/// Sequence numbers the [`EchoPlanner`] refuses.
fn echo_refuses(sequence: u64) -> bool {
    sequence % 5 == 3
}

impl Planner for EchoPlanner {
    fn info(&self) -> PlannerInfo {
        PlannerInfo {
            name: "fuzz-echo".into(),
            version: "0".into(),
            parameter_count: 0,
            grippers: GripperKind::ALL.to_vec(),
            weights_sha256: None,
            has_selector: false,
            default_switching: SwitchingPolicy::ZScore,
            sample_points: 1_024,
            provenance: "fuzz".into(),
        }
    }

    fn plan_batch(&mut self, batch: &[BatchItem<'_>]) -> Vec<Result<PlanOutcome, PlanError>> {
        let one = |f: &crate::frame::Frame| {
            if echo_refuses(f.sequence) {
                return Err(PlanError::precondition("cloud", "the fuzz planner refuses this frame"));
            }
            Ok(PlanOutcome {
                parallel: Vec::new(),
                vacuum: Vec::new(),
                switching: Switching {
                    policy: f.options.switching.unwrap_or(SwitchingPolicy::ZScore),
                    instances: Vec::new(),
                    ranked_picks: Vec::new(),
                },
                maps: None,
                used_points: f.points.len(),
                safety: SafetyReport::default(),
                timings: StageTimings::default(),
            })
        };
        batch.iter().map(|item| one(item.frame)).collect()
    }
}

/// The service of the stream target: the echo planner behind a real batcher, under the small
/// limit set; one per thread, never draining.
struct StreamRig {
    rt: tokio::runtime::Runtime,
    service: PlannerService,
    limits: Limits,
    _drain: tokio::sync::watch::Sender<bool>,
}

thread_local! {
    static STREAM_RIG: StreamRig = {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("a current-thread runtime");
        let config = BatcherConfig { max_batch_size: 4, max_queue_delay_us: 200, queue_capacity: 64 };
        let batcher = Batcher::start(Box::new(EchoPlanner), config).expect("the batcher's worker starts");
        let limits = limit_sets()[1].clone();
        let (drain, draining) = tokio::sync::watch::channel(false);
        StreamRig { rt, service: PlannerService::new(Arc::new(batcher), limits.clone(), draining), limits, _drain: drain }
    };
}

/// One gRPC length-prefixed message.
fn grpc_message(out: &mut Vec<u8>, compressed: bool, message: &[u8]) {
    out.push(compressed as u8);
    out.extend_from_slice(&(message.len() as u32).to_be_bytes());
    out.extend_from_slice(message);
}

/// How the stream of a [`plan_stream`] input ends after its requests.
enum Tail {
    /// The client closes the stream.
    Close,
    /// One more message, which decodes as this request.
    Frame(Box<pb::PlanRequest>),
    /// A message the transport refuses: the stream ends with an error (RESOURCE_EXHAUSTED
    /// when `too_large`).
    Broken { too_large: bool },
}

/// A `PlanStream` request stream through the service (the gRPC message framing, tonic's
/// decoder, validation, the batcher): one to five structured requests, then a close, a
/// message of arbitrary bytes, a truncated message, one flagged compressed without an
/// encoding, or one over the size limit, the body cut into chunks at arbitrary points.
/// Every decoded request gets exactly one answer, in order, with its id and sequence; an
/// answer's error is the one validation (or the planner) gives that frame, never INTERNAL; a
/// broken message ends the stream with one error after the answers.
pub fn plan_stream(data: &[u8]) {
    let mut s = ByteSource::new(data);
    let mut requests: Vec<pb::PlanRequest> = (0..1 + s.below(5)).map(|_| structured_request(&mut s)).collect();
    let mut body = Vec::new();
    for r in &requests {
        grpc_message(&mut body, false, &r.encode_to_vec());
    }
    let max_message = STREAM_RIG.with(|rig| rig.limits.max_message_bytes);
    let tail = match s.byte() % 6 {
        0 | 1 => Tail::Close,
        2 => {
            let bytes: Vec<u8> = (0..s.below(64)).map(|_| s.byte()).collect();
            grpc_message(&mut body, false, &bytes);
            match pb::PlanRequest::decode(bytes.as_slice()) {
                Ok(r) => Tail::Frame(Box::new(r)),
                Err(_) => Tail::Broken { too_large: false },
            }
        }
        3 => {
            let mut last = Vec::new();
            grpc_message(&mut last, false, &structured_request(&mut s).encode_to_vec());
            let cut = 1 + s.below(last.len() - 1);
            body.extend_from_slice(&last[..last.len() - cut]);
            Tail::Broken { too_large: false }
        }
        4 => {
            grpc_message(&mut body, true, &requests[0].encode_to_vec());
            Tail::Broken { too_large: false }
        }
        _ => {
            body.push(0);
            body.extend_from_slice(&(max_message.saturating_add(1).min(u32::MAX as usize) as u32).to_be_bytes());
            Tail::Broken { too_large: max_message < u32::MAX as usize }
        }
    };
    let mut cuts: Vec<usize> = (0..s.below(3)).map(|_| s.below(body.len() + 1)).collect();
    cuts.sort_unstable();
    let body = prost::bytes::Bytes::from(body);
    let mut chunks = Vec::new();
    let mut at = 0;
    for c in cuts.into_iter().chain([body.len()]) {
        chunks.push(Ok::<_, std::convert::Infallible>(http_body::Frame::data(body.slice(at..c))));
        at = c;
    }
    let answers: Vec<Result<pb::FramePlan, tonic::Status>> = STREAM_RIG.with(|rig| {
        let body = http_body_util::StreamBody::new(futures::stream::iter(chunks));
        let decoder = tonic::codec::Codec::decoder(&mut tonic_prost::ProstCodec::<pb::FramePlan, pb::PlanRequest>::default());
        let incoming = tonic::Streaming::new_request(decoder, body, None, Some(rig.limits.max_message_bytes));
        rig.rt.block_on(async {
            match rig.service.plan_stream(tonic::Request::new(incoming)).await {
                Ok(r) => r.into_inner().collect().await,
                Err(status) => panic!("PlanStream refused the whole stream: {status:?}"),
            }
        })
    });
    let broken = match tail {
        Tail::Close => None,
        Tail::Frame(r) => {
            requests.push(*r);
            None
        }
        Tail::Broken { too_large } => Some(too_large),
    };
    let expected = requests.len() + usize::from(broken.is_some());
    assert_eq!(
        answers.len(),
        expected,
        "{} requests{} gave {} answers",
        requests.len(),
        if broken.is_some() { " and a broken message" } else { "" },
        answers.len()
    );
    let served = EchoPlanner.info();
    let limits = STREAM_RIG.with(|rig| rig.limits.clone());
    for (i, (answer, req)) in answers.iter().zip(&requests).enumerate() {
        let plan = answer.as_ref().unwrap_or_else(|s| panic!("frame {i}: the stream failed instead of answering: {s:?}"));
        assert_eq!((plan.frame_id.as_str(), plan.sequence), (req.frame_id.as_str(), req.sequence), "frame {i}: answers out of order");
        let want = match multigrasp_api::frame_from_request(req.clone(), &limits, &served.served()) {
            Err(e) => Some((e.code(), e.field().to_string())),
            Ok(_) if echo_refuses(req.sequence) => Some((Code::FailedPrecondition, "cloud".to_string())),
            Ok(_) => None,
        };
        let got = plan.error.as_ref().map(|e| (Code::from_i32(e.code), e.field.clone()));
        assert_eq!(got, want, "frame {i}: {:?}", plan.error);
        assert_eq!(plan.error.is_none(), plan.summary.is_some(), "frame {i}: an answer without its summary");
    }
    if let Some(too_large) = broken {
        let status = answers[expected - 1].as_ref().expect_err("a broken message must end the stream with an error");
        if too_large {
            assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
        }
    }
}

/// Seeds of the configuration and checkpoint targets.
pub mod seeds {
    use serde_json::Value;

    use crate::config::{Config, PlannerKind};

    /// `value` (a JSON object of scalars, arrays and tables) as TOML.
    fn toml_of(value: &Value) -> String {
        fn scalar(v: &Value) -> Option<String> {
            match v {
                Value::Bool(b) => Some(b.to_string()),
                Value::Number(n) => Some(n.to_string()),
                Value::String(s) => Some(format!("{s:?}")),
                Value::Array(a) => a.iter().map(scalar).collect::<Option<Vec<_>>>().map(|items| format!("[{}]", items.join(", "))),
                _ => None,
            }
        }
        fn table(out: &mut String, path: &str, map: &serde_json::Map<String, Value>) {
            if !path.is_empty() {
                out.push_str(&format!("\n[{path}]\n"));
            }
            for (k, v) in map {
                if let Some(s) = scalar(v) {
                    out.push_str(&format!("{k} = {s}\n"));
                }
            }
            for (k, v) in map {
                if let Value::Object(m) = v {
                    table(out, &if path.is_empty() { k.clone() } else { format!("{path}.{k}") }, m);
                }
            }
        }
        let mut out = String::new();
        if let Value::Object(m) = value {
            table(&mut out, "", m);
        }
        out
    }

    /// Configuration files: the container image's, every key at its default (both planners),
    /// and a short one.
    pub fn server_config() -> Vec<Vec<u8>> {
        let full = |kind| {
            let mut c = Config::default();
            c.planner.kind = kind;
            toml_of(&serde_json::to_value(&c).unwrap_or_default()).into_bytes()
        };
        vec![
            include_bytes!("../deploy/config/multigrasp.toml").to_vec(),
            full(PlannerKind::Multigraspnet),
            full(PlannerKind::Analytic),
            b"[planner]\nkind = \"analytic\"\n[limits]\nmin_points = 16\n[batcher]\nmax_batch_size = 8\n".to_vec(),
        ]
    }

    /// A safetensors file by hand: a JSON header of `(name, dtype, shape, bytes)`.
    fn safetensors(tensors: &[(&str, &str, &[usize], &[u8])]) -> Vec<u8> {
        let mut header = serde_json::Map::new();
        let mut data = Vec::new();
        for (name, dtype, shape, bytes) in tensors {
            let entry = serde_json::json!({ "dtype": dtype, "shape": shape, "data_offsets": [data.len(), data.len() + bytes.len()] });
            header.insert(name.to_string(), entry);
            data.extend_from_slice(bytes);
        }
        let header = Value::Object(header).to_string().into_bytes();
        [(header.len() as u64).to_le_bytes().as_slice(), &header, &data].concat()
    }

    /// Small weights files of every dtype the reader takes (and one it skips).
    pub fn checkpoint_safetensors() -> Vec<Vec<u8>> {
        let f32s: Vec<u8> = [0.5f32, -1.0, 2.0, 0.0, 1e-3, 3.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let f64s: Vec<u8> = [0.25f64, -4.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        vec![
            safetensors(&[("backbone.conv0.kernel", "F32", &[1, 2, 3], &f32s)]),
            safetensors(&[("a.weight", "F16", &[2, 2], &[0x00, 0x3c, 0x00, 0xc0, 0x00, 0x00, 0xff, 0x7b]), ("b.bias", "F64", &[2], &f64s)]),
            safetensors(&[("bn.num_batches_tracked", "I64", &[1], &7i64.to_le_bytes()), ("c", "BF16", &[1], &[0x80, 0x3f])]),
            safetensors(&[]),
        ]
    }

    /// Manifests: the embedded model's and the base model's.
    pub fn checkpoint_manifest() -> Vec<Vec<u8>> {
        vec![crate::planner::DEFAULT_MANIFEST.as_bytes().to_vec(), include_bytes!("../models/multigraspnet-base.manifest.json").to_vec()]
    }
}
