//! Fuzzing entry points of the server crate, shared by the bounded stable tests
//! (`tests/fuzz_server.rs`) and the libFuzzer targets under `fuzz/`: the token file, the
//! `authorization` header, the `grpc-timeout` header, and validated requests through a
//! planner.

use multigrasp_api::fuzz_targets::{ByteSource, limit_sets, structured_request};

use crate::auth::{AuthError, TokenLoadError, TokenTable};
use crate::error::PlanError;
use crate::plan::EventSink;
use crate::planner::{BatchItem, Planner};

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
