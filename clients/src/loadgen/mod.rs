//! Load generation against the planner: closed loop (N streams, one frame in flight each)
//! and open loop (frames at a fixed arrival rate, latency measured from each frame's
//! intended send time so a stalled server cannot hide its queueing: no coordinated
//! omission). Runs end after a number of frames or a duration, whichever comes first.

mod report;
mod soak;

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use futures::StreamExt;
use multigrasp_api::v1 as pb;
use tokio::sync::{Mutex, Semaphore, mpsc};
use tokio::time::Instant;

use crate::planner::{ClientError, PlannerClient};
pub use report::{Latency, Recorder, Report, RunInfo, code_name, table};
pub use soak::{
    ACCEPTED_P99_MARGIN, RSS_GROWTH_LIMIT, SOAK_STREAM_WINDOW, SoakPhase, SoakReport, SoakSpec, StreamCheck, resident_mib, soak,
    soak_table, violations,
};

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Mode {
    /// `concurrency` `PlanStream`s, each sending its next frame when the last is answered.
    Closed { concurrency: usize },
    /// `rate_hz` frames per second as single-frame calls (balanced per frame), at most
    /// `max_in_flight` outstanding; a frame that waits for a slot is late, and its latency
    /// says so.
    Open { rate_hz: f64, max_in_flight: usize },
}

#[derive(Clone, Debug)]
pub struct LoadSpec {
    pub mode: Mode,
    /// Stop after this many frames (answered or failed).
    pub frames: Option<u64>,
    /// Stop sending after this long.
    pub duration: Option<Duration>,
    /// Unmeasured frames first (one at a time), to open connections on every endpoint.
    pub warmup_frames: u64,
    /// The frame sent (its `sequence` is rewritten per send).
    pub request: pb::PlanRequest,
    pub label: String,
    pub points: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("load spec {field}: {reason}")]
    Spec { field: &'static str, reason: String },
    #[error("warm-up frame failed: {0}")]
    Warmup(ClientError),
}

impl LoadSpec {
    fn validate(&self) -> Result<(), LoadError> {
        let bad = |field, reason: &str| Err(LoadError::Spec { field, reason: reason.into() });
        if self.frames.is_none() && self.duration.is_none() {
            return bad("frames", "give a frame count, a duration or both");
        }
        match self.mode {
            Mode::Closed { concurrency: 0 } => bad("concurrency", "must be ≥ 1"),
            Mode::Open { rate_hz, .. } if !(rate_hz.is_finite() && rate_hz > 0.0) => bad("rate", "must be > 0"),
            Mode::Open { max_in_flight: 0, .. } => bad("max_in_flight", "must be ≥ 1"),
            _ => Ok(()),
        }
    }

    fn info(&self, client: &PlannerClient) -> RunInfo {
        let (mode, concurrency, rate_hz) = match self.mode {
            Mode::Closed { concurrency } => ("closed", Some(concurrency), None),
            Mode::Open { rate_hz, .. } => ("open", None, Some(rate_hz)),
        };
        RunInfo {
            label: self.label.clone(),
            mode: mode.into(),
            concurrency,
            rate_hz,
            targets: client.config().targets.clone(),
            points: self.points,
        }
    }
}

/// Hands out frame numbers until the count or the time is used up.
struct Budget {
    issued: AtomicU64,
    frames: Option<u64>,
    end: Option<Instant>,
}

impl Budget {
    fn take(&self) -> Option<u64> {
        if self.end.is_some_and(|e| Instant::now() >= e) {
            return None;
        }
        let n = self.issued.fetch_add(1, Ordering::Relaxed);
        if self.frames.is_some_and(|f| n >= f) { None } else { Some(n) }
    }
}

fn frame(template: &pb::PlanRequest, n: u64, tag: &str) -> pb::PlanRequest {
    let mut r = template.clone();
    r.sequence = n;
    r.frame_id = format!("{tag}-{n}");
    r
}

/// Runs `spec` against `client`.
pub async fn run(client: &PlannerClient, spec: &LoadSpec) -> Result<Report, LoadError> {
    spec.validate()?;
    for i in 0..spec.warmup_frames {
        client.plan(frame(&spec.request, i, "warmup")).await.map_err(LoadError::Warmup)?;
    }
    let recorder = Arc::new(Mutex::new(Recorder::new()));
    let started = Instant::now();
    let budget = Arc::new(Budget { issued: AtomicU64::new(0), frames: spec.frames, end: spec.duration.map(|d| started + d) });
    match spec.mode {
        Mode::Closed { concurrency } => closed_loop(client, spec, concurrency, budget, recorder.clone()).await,
        Mode::Open { rate_hz, max_in_flight } => open_loop(client, spec, rate_hz, max_in_flight, started, budget, recorder.clone()).await,
    }
    let elapsed = started.elapsed();
    let rec = recorder.lock().await;
    Ok(rec.finish(spec.info(client), elapsed))
}

async fn closed_loop(client: &PlannerClient, spec: &LoadSpec, concurrency: usize, budget: Arc<Budget>, rec: Arc<Mutex<Recorder>>) {
    let workers = (0..concurrency).map(|w| {
        let (tx, rx) = mpsc::channel::<pb::PlanRequest>(1);
        let mut answers = client.plan_stream(tokio_stream::wrappers::ReceiverStream::new(rx));
        let budget = budget.clone();
        let rec = rec.clone();
        let template = spec.request.clone();
        async move {
            while let Some(n) = budget.take() {
                let sent = Instant::now();
                if tx.send(frame(&template, n, &format!("closed{w}"))).await.is_err() {
                    break;
                }
                match answers.next().await {
                    Some(Ok(_)) => rec.lock().await.ok(sent.elapsed()),
                    Some(Err(e)) => rec.lock().await.error(e.code(), sent.elapsed()),
                    None => break,
                }
            }
        }
    });
    futures::future::join_all(workers).await;
}

async fn open_loop(
    client: &PlannerClient,
    spec: &LoadSpec,
    rate_hz: f64,
    max_in_flight: usize,
    started: Instant,
    budget: Arc<Budget>,
    rec: Arc<Mutex<Recorder>>,
) {
    let slots = Arc::new(Semaphore::new(max_in_flight));
    let interval = Duration::from_secs_f64(1.0 / rate_hz);
    let mut tasks = tokio::task::JoinSet::new();
    let mut i: u32 = 0;
    loop {
        // The schedule is fixed in advance: t_i = start + i / rate.
        let intended = started + interval * i;
        i += 1;
        tokio::time::sleep_until(intended).await;
        let Some(n) = budget.take() else { break };
        // Waiting for a slot delays the send, not the clock the latency is measured from.
        let Ok(permit) = slots.clone().acquire_owned().await else { break };
        let client = client.clone();
        let rec = rec.clone();
        let req = frame(&spec.request, n, "open");
        tasks.spawn(async move {
            let result = client.plan(req).await;
            let latency = intended.elapsed();
            drop(permit);
            match result {
                Ok(_) => rec.lock().await.ok(latency),
                Err(e) => rec.lock().await.error(e.code(), latency),
            }
        });
        while tasks.try_join_next().is_some() {}
    }
    while tasks.join_next().await.is_some() {}
}
