//! Prometheus metrics (SPEC §6): one function per metric so names and labels live here only.
//! Recording is a no-op until `install` has run, which keeps unit tests free of globals.

use std::net::SocketAddr;
use std::time::Duration;

use metrics::{counter, gauge, histogram};
use metrics_exporter_prometheus::{BuildError, Matcher, PrometheusBuilder};

const REQUESTS: &str = "multigrasp_requests_total";
const FRAMES: &str = "multigrasp_frames_total";
const QUEUE_WAIT: &str = "multigrasp_queue_wait_seconds";
const BATCH_COMPUTE: &str = "multigrasp_batch_compute_seconds";
const STAGE: &str = "multigrasp_stage_seconds";
const BATCH_SIZE: &str = "multigrasp_batch_size";
const QUEUE_DEPTH: &str = "multigrasp_queue_depth";
const IN_FLIGHT: &str = "multigrasp_in_flight";
const DROPPED: &str = "multigrasp_dropped_before_compute_total";
const PANICS: &str = "multigrasp_planner_panics_total";
const FRAME_LATENCY: &str = "multigrasp_frame_latency_seconds";

/// Latency buckets from 0.5 ms to 10 s.
const SECONDS_BUCKETS: &[f64] = &[0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 2.0, 5.0, 10.0];
/// One bucket per batch size up to 16, then powers of two.
const BATCH_BUCKETS: &[f64] = &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0, 16.0, 32.0, 64.0];

/// Starts the HTTP exporter on `addr` (`GET /metrics`).
pub fn install(addr: SocketAddr) -> Result<(), BuildError> {
    PrometheusBuilder::new()
        .with_http_listener(addr)
        .set_buckets_for_metric(Matcher::Full(BATCH_SIZE.into()), BATCH_BUCKETS)?
        .set_buckets_for_metric(Matcher::Suffix("_seconds".into()), SECONDS_BUCKETS)?
        .install()
}

/// A finished RPC, by method and gRPC status code name.
pub fn request(method: &'static str, code: &'static str) {
    counter!(REQUESTS, "method" => method, "code" => code).increment(1);
}

/// A finished frame (one per PlanStream message, one per Plan call), by outcome.
pub fn frame(outcome: &'static str, latency: Duration) {
    counter!(FRAMES, "outcome" => outcome).increment(1);
    histogram!(FRAME_LATENCY, "outcome" => outcome).record(latency.as_secs_f64());
}

pub fn queue_wait(d: Duration) {
    histogram!(QUEUE_WAIT).record(d.as_secs_f64());
}

pub fn batch_compute(d: Duration) {
    histogram!(BATCH_COMPUTE).record(d.as_secs_f64());
}

pub fn stage_time(stage: &'static str, d: Duration) {
    histogram!(STAGE, "stage" => stage).record(d.as_secs_f64());
}

pub fn batch_size(n: usize) {
    histogram!(BATCH_SIZE).record(n as f64);
}

pub fn queue_depth(n: usize) {
    gauge!(QUEUE_DEPTH).set(n as f64);
}

pub fn in_flight(n: usize) {
    gauge!(IN_FLIGHT).set(n as f64);
}

/// A frame removed from a batch before compute (`cancelled`, `deadline_exceeded`).
pub fn dropped(reason: &'static str) {
    counter!(DROPPED, "reason" => reason).increment(1);
}

pub fn planner_panic() {
    counter!(PANICS).increment(1);
}
