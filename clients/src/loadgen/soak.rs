//! A soak with overload against one server: measure its capacity, then hold open-loop load
//! (single-frame calls at a fixed rate) and closed-loop `PlanStream` load at multiples of
//! it, and check what overload must not break: refusals are RESOURCE_EXHAUSTED and quick,
//! accepted frames keep a bounded latency, streams lose, duplicate and reorder nothing,
//! resident memory does not creep, and the server is still SERVING at the end.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex as StdMutex};
use std::time::Duration;

use futures::StreamExt;
use multigrasp_api::v1 as pb;
use serde::Serialize;
use tokio::sync::Mutex;
use tokio::time::Instant;

use super::{LoadError, LoadSpec, Mode, Recorder, Report, RunInfo, frame, run};
use crate::planner::{ClientError, PlannerClient};

/// Open-loop outstanding frames allowed: far above what the server queues, so the server,
/// not the generator, decides what is refused.
const SOAK_MAX_IN_FLIGHT: usize = 4096;
/// Frames each soak stream keeps in flight (the client's `stream_window`): more than one, so
/// that loss, duplication and reordering could show.
pub const SOAK_STREAM_WINDOW: usize = 4;
/// Accepted frames may wait this many times the worst queueing the server's limits allow,
/// when the load generator runs on another machine than the server.
pub const ACCEPTED_P99_MARGIN: f64 = 2.0;
/// Resident memory after the run may exceed that after warm-up by this fraction.
pub const RSS_GROWTH_LIMIT: f64 = 0.10;

#[derive(Clone, Debug)]
pub struct SoakSpec {
    /// The capacity measurement (closed loop at twice the batch size), followed by as long
    /// again at the top load factor: the warm-up, after which resident memory is the baseline
    /// (so the allocator's working set under overload is not taken for a leak).
    pub warmup: Duration,
    /// Each overload phase (open loop, then closed-loop streams, per factor).
    pub phase: Duration,
    /// Load as multiples of the measured capacity, e.g. `[2.0, 4.0]`.
    pub factors: Vec<f64>,
    pub request: pb::PlanRequest,
    pub points: usize,
    /// The server's process on this machine, for its resident memory (Linux `/proc`).
    pub server_pid: Option<u32>,
    /// The accepted-p99 bound's margin ([`ACCEPTED_P99_MARGIN`] with the load generator on
    /// its own machine; more where it shares the server's cores and slows it).
    pub accepted_p99_margin: f64,
}

/// One `PlanStream` phase's bookkeeping: every frame sent must be answered once, in order.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct StreamCheck {
    pub streams: usize,
    pub window: usize,
    pub sent: u64,
    pub answered: u64,
    /// Sent but never answered (the stream ended first).
    pub lost: u64,
    /// Answers naming a frame already answered.
    pub duplicated: u64,
    /// Answers naming a frame other than the oldest unanswered one.
    pub out_of_order: u64,
    /// Answers without a frame id (a whole-call failure), counted against the oldest frame.
    pub unidentified: u64,
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct SoakPhase {
    pub factor: f64,
    pub load: Report,
    /// The p99 an accepted frame may reach in this phase: the spec's margin × (the queue and
    /// one batch ahead of it) / the frames per second the saturated server answered in it
    /// (its own service rate then, whatever else took the machine's cores).
    pub accepted_p99_bound_ms: f64,
    /// Closed-loop stream phases only.
    pub streams: Option<StreamCheck>,
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct SoakReport {
    pub capacity: Report,
    pub capacity_fps: f64,
    pub max_batch_size: u32,
    pub queue_capacity: u32,
    pub phases: Vec<SoakPhase>,
    pub rss_after_warmup_mib: Option<f64>,
    pub rss_after_mib: Option<f64>,
    pub serving_after: bool,
    /// Every requirement the run broke; empty when it passed.
    pub violations: Vec<String>,
}

/// Resident memory of `pid`, MiB, from `/proc/PID/status` (`None` off Linux or when gone).
pub fn resident_mib(pid: u32) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Runs the soak. `client` should not retry RESOURCE_EXHAUSTED (the default policy does not).
pub async fn soak(client: &PlannerClient, spec: &SoakSpec) -> Result<SoakReport, LoadError> {
    let bad = |field, reason: &str| Err(LoadError::Spec { field, reason: reason.into() });
    if spec.factors.is_empty() || spec.factors.iter().any(|f| !(f.is_finite() && *f > 0.0)) {
        return bad("factors", "give one or more load factors > 0");
    }
    if !(spec.accepted_p99_margin.is_finite() && spec.accepted_p99_margin >= 1.0) {
        return bad("accepted_p99_margin", "must be ≥ 1");
    }
    let info = client.model_info().await.map_err(LoadError::Warmup)?;
    let (batch, queue) = (info.max_batch_size.max(1), info.queue_capacity);
    let load = |mode, duration, label: String| LoadSpec {
        mode,
        frames: None,
        duration: Some(duration),
        warmup_frames: 0,
        request: spec.request.clone(),
        label,
        points: spec.points,
    };
    let capacity_streams = 2 * batch as usize;
    let capacity =
        run(client, &LoadSpec { warmup_frames: 2, ..load(Mode::Closed { concurrency: capacity_streams }, spec.warmup, "capacity".into()) })
            .await?;
    let capacity_fps = capacity.throughput_fps;
    if capacity_fps <= 0.0 {
        return bad("warmup", "no frame was answered while measuring capacity");
    }
    let bound_ms = |load: &Report| spec.accepted_p99_margin * f64::from(queue + batch) / load.throughput_fps * 1e3;
    let window = client.config().stream_window.max(1);
    let overload = |factor: f64, duration: Duration| {
        let rate_hz = factor * capacity_fps;
        let open = load(Mode::Open { rate_hz, max_in_flight: SOAK_MAX_IN_FLIGHT }, duration, format!("open {factor}x"));
        // Frames in flight at `factor` times what the server holds (its queue and a batch).
        let streams = ((factor * f64::from(queue + batch)) / window as f64).ceil().max(1.0) as usize;
        async move {
            let open = run(client, &open).await?;
            let open = SoakPhase { factor, accepted_p99_bound_ms: bound_ms(&open), load: open, streams: None };
            let (load, check) = stream_phase(client, spec, streams, window, duration, format!("streams {factor}x")).await;
            let streams = SoakPhase { factor, accepted_p99_bound_ms: bound_ms(&load), load, streams: Some(check) };
            Ok::<_, LoadError>([open, streams])
        }
    };
    let top = spec.factors.iter().copied().fold(0.0, f64::max);
    overload(top, spec.warmup / 2).await?;
    let rss_after_warmup_mib = spec.server_pid.and_then(resident_mib);

    let mut phases = Vec::new();
    for &factor in &spec.factors {
        phases.extend(overload(factor, spec.phase).await?);
    }

    let rss_after_mib = spec.server_pid.and_then(resident_mib);
    let probes = client.probe_endpoints().await;
    let serving_after = !probes.is_empty() && probes.iter().all(|e| e.healthy);
    let mut report = SoakReport {
        capacity,
        capacity_fps,
        max_batch_size: batch,
        queue_capacity: queue,
        phases,
        rss_after_warmup_mib,
        rss_after_mib,
        serving_after,
        violations: Vec::new(),
    };
    report.violations = violations(&report);
    Ok(report)
}

/// What the report breaks. Open-loop refusals must come back faster than the slowest
/// accepted frame of the same phase (a relative bound: the machines are noisy), accepted
/// frames within the queueing bound, only RESOURCE_EXHAUSTED may fail, and the top factor
/// must refuse some.
pub fn violations(r: &SoakReport) -> Vec<String> {
    let mut v = Vec::new();
    for p in &r.phases {
        let name = &p.load.run.label;
        for (code, n) in &p.load.errors {
            if code != "RESOURCE_EXHAUSTED" {
                v.push(format!("{name}: {n} frames failed with {code}"));
            }
        }
        if p.load.frames_ok == 0 {
            v.push(format!("{name}: no frame was answered"));
        } else if p.load.latency_ms.p99 > p.accepted_p99_bound_ms {
            v.push(format!("{name}: accepted p99 {:.1} ms over the bound {:.1} ms", p.load.latency_ms.p99, p.accepted_p99_bound_ms));
        }
        // On a stream a refusal waits for the frames ahead of it (answers are in order), so
        // only single-frame calls show how fast the server refuses.
        if let Some(refused) = &p.load.refused_latency_ms
            && p.streams.is_none()
            && p.load.frames_ok > 0
            && refused.p99 >= p.load.latency_ms.max
        {
            v.push(format!(
                "{name}: refusal p99 {:.1} ms not below the slowest accepted frame {:.1} ms",
                refused.p99, p.load.latency_ms.max
            ));
        }
        if let Some(s) = &p.streams
            && s.lost + s.duplicated + s.out_of_order > 0
        {
            v.push(format!("{name}: {} lost, {} duplicated, {} out of order of {} sent", s.lost, s.duplicated, s.out_of_order, s.sent));
        }
    }
    let top = r.phases.iter().map(|p| p.factor).fold(0.0, f64::max);
    for p in r.phases.iter().filter(|p| p.factor == top && p.factor > 1.0) {
        if p.load.errors.get("RESOURCE_EXHAUSTED").copied().unwrap_or(0) == 0 {
            v.push(format!("{}: nothing was refused, so the load was not an overload", p.load.run.label));
        }
    }
    if let (Some(before), Some(after)) = (r.rss_after_warmup_mib, r.rss_after_mib)
        && after > before * (1.0 + RSS_GROWTH_LIMIT)
    {
        v.push(format!(
            "resident memory {after:.1} MiB after the run, {before:.1} MiB after warm-up (limit +{:.0} %)",
            RSS_GROWTH_LIMIT * 100.0
        ));
    }
    if !r.serving_after {
        v.push("the server is not SERVING after the run".into());
    }
    v
}

/// `streams` `PlanStream`s, each keeping `window` frames in flight for the phase.
async fn stream_phase(
    client: &PlannerClient,
    spec: &SoakSpec,
    streams: usize,
    window: usize,
    duration: Duration,
    label: String,
) -> (Report, StreamCheck) {
    let recorder = Arc::new(Mutex::new(Recorder::new()));
    let started = Instant::now();
    let end = started + duration;
    let workers = (0..streams).map(|w| {
        let recorder = recorder.clone();
        let template = spec.request.clone();
        async move {
            // Frames the client has taken from the source, oldest first, with their send time.
            let sent: Arc<StdMutex<VecDeque<(String, Instant)>>> = Arc::default();
            let source = {
                let sent = sent.clone();
                futures::stream::unfold(0u64, move |n| {
                    let sent = sent.clone();
                    let template = template.clone();
                    async move {
                        if Instant::now() >= end {
                            return None;
                        }
                        let f = frame(&template, n, &format!("stream{w}"));
                        sent.lock().unwrap_or_else(|p| p.into_inner()).push_back((f.frame_id.clone(), Instant::now()));
                        Some((f, n + 1))
                    }
                })
            };
            let mut answers = client.plan_stream(source);
            let mut check = StreamCheck::default();
            let mut answered_ids = std::collections::HashSet::new();
            while let Some(answer) = answers.next().await {
                check.answered += 1;
                let front = sent.lock().unwrap_or_else(|p| p.into_inner()).pop_front();
                let id = match &answer {
                    Ok(plan) => Some(plan.frame_id.clone()),
                    Err(ClientError::Frame { frame_id, .. }) => Some(frame_id.clone()),
                    Err(_) => None,
                };
                match (&id, &front) {
                    (Some(id), _) if !answered_ids.insert(id.clone()) => check.duplicated += 1,
                    (Some(id), Some((expected, _))) if id != expected => check.out_of_order += 1,
                    (None, _) => check.unidentified += 1,
                    _ => {}
                }
                let latency = front.map_or(Duration::ZERO, |(_, t)| t.elapsed());
                match answer {
                    Ok(_) => recorder.lock().await.ok(latency),
                    Err(e) => recorder.lock().await.error(e.code(), latency),
                }
            }
            check.sent = check.answered + sent.lock().unwrap_or_else(|p| p.into_inner()).len() as u64;
            check.lost = check.sent - check.answered;
            check
        }
    });
    let checks = futures::future::join_all(workers).await;
    let elapsed = started.elapsed();
    let mut total = StreamCheck { streams, window, ..StreamCheck::default() };
    for c in checks {
        total.sent += c.sent;
        total.answered += c.answered;
        total.lost += c.lost;
        total.duplicated += c.duplicated;
        total.out_of_order += c.out_of_order;
        total.unidentified += c.unidentified;
    }
    let info = RunInfo {
        label,
        mode: "closed".into(),
        concurrency: Some(streams),
        rate_hz: None,
        targets: client.config().targets.clone(),
        points: spec.points,
    };
    (recorder.lock().await.finish(info, elapsed), total)
}

/// The soak as a table: the capacity run, each phase, and the verdict.
pub fn soak_table(r: &SoakReport) -> String {
    let mut reports = vec![r.capacity.clone()];
    reports.extend(r.phases.iter().map(|p| p.load.clone()));
    let mut s = super::table(&reports);
    s += &format!("capacity {:.2} frames/s (batch {}, queue {})\n", r.capacity_fps, r.max_batch_size, r.queue_capacity);
    for p in &r.phases {
        s += &format!("{}: accepted p99 {:.1} ms, bound {:.1} ms\n", p.load.run.label, p.load.latency_ms.p99, p.accepted_p99_bound_ms);
    }
    for (p, c) in r.phases.iter().filter_map(|p| p.streams.as_ref().map(|c| (p, c))) {
        s += &format!(
            "{}: {} streams × window {}: {} sent, {} answered, {} lost, {} duplicated, {} out of order\n",
            p.load.run.label, c.streams, c.window, c.sent, c.answered, c.lost, c.duplicated, c.out_of_order
        );
    }
    let mib = |m: Option<f64>| m.map_or("-".into(), |m| format!("{m:.1} MiB"));
    s += &format!(
        "resident memory: after warm-up {}, after the run {}; SERVING after: {}\n",
        mib(r.rss_after_warmup_mib),
        mib(r.rss_after_mib),
        r.serving_after
    );
    if r.violations.is_empty() {
        s += "verdict: pass\n";
    } else {
        for v in &r.violations {
            s += &format!("violation: {v}\n");
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use tonic::Code;

    fn load(label: &str, ok_ms: &[u64], refused_ms: &[u64]) -> Report {
        let mut r = Recorder::new();
        for &ms in ok_ms {
            r.ok(Duration::from_millis(ms));
        }
        for &ms in refused_ms {
            r.error(Some(Code::ResourceExhausted), Duration::from_millis(ms));
        }
        let info = RunInfo { label: label.into(), mode: "open".into(), concurrency: None, rate_hz: None, targets: vec![], points: 1 };
        r.finish(info, Duration::from_secs(1))
    }

    fn report(phases: Vec<SoakPhase>, rss: (f64, f64)) -> SoakReport {
        SoakReport {
            capacity: load("capacity", &[10], &[]),
            capacity_fps: 10.0,
            max_batch_size: 1,
            queue_capacity: 4,
            phases,
            rss_after_warmup_mib: Some(rss.0),
            rss_after_mib: Some(rss.1),
            serving_after: true,
            violations: Vec::new(),
        }
    }

    fn phase(load: Report, streams: Option<StreamCheck>) -> SoakPhase {
        SoakPhase { factor: 4.0, load, accepted_p99_bound_ms: 500.0, streams }
    }

    #[test]
    fn a_clean_overload_passes() {
        let open = phase(load("open", &[100, 200], &[5, 6]), None);
        // A stream's refusals wait behind its earlier frames: slow, and allowed.
        let streams = phase(load("streams", &[100, 200], &[300]), Some(StreamCheck { sent: 3, answered: 3, ..StreamCheck::default() }));
        assert_eq!(violations(&report(vec![open, streams], (100.0, 109.0))), Vec::<String>::new());
    }

    #[test]
    fn each_broken_requirement_is_named() {
        let slow_refusal = phase(load("open", &[100, 200], &[250]), None);
        let over_bound = phase(load("late", &[600], &[1]), None);
        let lossy = phase(load("streams", &[100], &[1]), Some(StreamCheck { sent: 5, answered: 4, lost: 1, ..StreamCheck::default() }));
        let mut r = report(vec![slow_refusal, over_bound, lossy], (100.0, 111.0));
        r.serving_after = false;
        let v = violations(&r);
        let has = |needle: &str| v.iter().any(|m| m.contains(needle));
        assert!(has("open: refusal p99"), "{v:?}");
        assert!(has("late: accepted p99"), "{v:?}");
        assert!(has("streams: 1 lost"), "{v:?}");
        assert!(has("resident memory"), "{v:?}");
        assert!(has("not SERVING"), "{v:?}");
        assert_eq!(v.len(), 5, "{v:?}");
    }

    #[test]
    fn an_overload_that_refuses_nothing_is_not_one() {
        let v = violations(&report(vec![phase(load("open", &[100], &[]), None)], (100.0, 100.0)));
        assert!(v.iter().any(|m| m.contains("nothing was refused")), "{v:?}");
    }
}
