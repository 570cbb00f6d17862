//! What a load run measured: an HDR latency histogram, outcomes by status code, throughput.

use std::collections::BTreeMap;
use std::time::Duration;

use hdrhistogram::Histogram;
use serde::Serialize;
use tonic::Code;

/// Largest latency the histogram holds, µs (longer ones are clamped to it).
pub const MAX_TRACKED_LATENCY_US: u64 = 600_000_000;
/// Significant decimal digits kept by the histogram (0.1 % resolution).
pub const HISTOGRAM_SIGFIGS: u8 = 3;

pub use multigrasp_api::code_name;

/// Latencies and outcomes as they come in.
pub struct Recorder {
    latency_us: Histogram<u64>,
    /// Time to a RESOURCE_EXHAUSTED answer: load shedding must be quick.
    refused_us: Histogram<u64>,
    ok: u64,
    errors: BTreeMap<String, u64>,
}

fn histogram() -> Histogram<u64> {
    // Constant bounds within hdrhistogram's limits (low ≥ 1, high ≥ 2·low, sigfigs ≤ 5): no
    // input reaches this.
    Histogram::new_with_bounds(1, MAX_TRACKED_LATENCY_US, HISTOGRAM_SIGFIGS).expect("constant histogram bounds are valid")
}

fn record(h: &mut Histogram<u64>, latency: Duration) {
    h.saturating_record((latency.as_micros() as u64).clamp(1, MAX_TRACKED_LATENCY_US));
}

fn latency(h: &Histogram<u64>) -> Latency {
    let q = |p: f64| h.value_at_quantile(p) as f64 / 1e3;
    Latency { p50: q(0.50), p90: q(0.90), p99: q(0.99), max: h.max() as f64 / 1e3, mean: h.mean() / 1e3 }
}

impl Default for Recorder {
    fn default() -> Self {
        Recorder::new()
    }
}

impl Recorder {
    pub fn new() -> Self {
        Recorder { latency_us: histogram(), refused_us: histogram(), ok: 0, errors: BTreeMap::new() }
    }

    pub fn ok(&mut self, latency: Duration) {
        self.ok += 1;
        record(&mut self.latency_us, latency);
    }

    /// A failed frame answered after `latency`; `None` = no gRPC code (a local error).
    pub fn error(&mut self, code: Option<Code>, latency: Duration) {
        let name = code.map_or("CLIENT", code_name);
        *self.errors.entry(name.to_string()).or_default() += 1;
        if code == Some(Code::ResourceExhausted) {
            record(&mut self.refused_us, latency);
        }
    }

    pub fn finish(&self, run: RunInfo, elapsed: Duration) -> Report {
        let secs = elapsed.as_secs_f64();
        Report {
            run,
            frames_ok: self.ok,
            frames_failed: self.errors.values().sum(),
            errors: self.errors.clone(),
            elapsed_s: secs,
            throughput_fps: if secs > 0.0 { self.ok as f64 / secs } else { 0.0 },
            latency_ms: latency(&self.latency_us),
            refused_latency_ms: (!self.refused_us.is_empty()).then(|| latency(&self.refused_us)),
        }
    }
}

/// What was run.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct RunInfo {
    pub label: String,
    /// "closed" or "open".
    pub mode: String,
    pub concurrency: Option<usize>,
    pub rate_hz: Option<f64>,
    pub targets: Vec<String>,
    pub points: usize,
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Latency {
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub max: f64,
    pub mean: f64,
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Report {
    #[serde(flatten)]
    pub run: RunInfo,
    pub frames_ok: u64,
    pub frames_failed: u64,
    pub errors: BTreeMap<String, u64>,
    pub elapsed_s: f64,
    pub throughput_fps: f64,
    /// Answered frames.
    pub latency_ms: Latency,
    /// Frames refused with RESOURCE_EXHAUSTED, if any were.
    pub refused_latency_ms: Option<Latency>,
}

/// A table of runs; throughput and p99 also as ratios to the first row.
pub fn table(reports: &[Report]) -> String {
    let mut s = format!(
        "{:<24} {:>6} {:>5} {:>7} {:>8} {:>9} {:>8} {:>8} {:>8} {:>8} {:>8} {:>7} {:>11}  errors\n",
        "run", "mode", "conc", "rate/s", "ok", "frames/s", "p50 ms", "p90 ms", "p99 ms", "max ms", "×thrpt", "×p99", "refused p99"
    );
    let base = reports.first();
    for r in reports {
        let ratio = |a: f64, b: f64| if b > 0.0 { format!("{:.2}", a / b) } else { "-".into() };
        let errors = if r.errors.is_empty() {
            "-".to_string()
        } else {
            r.errors.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>().join(",")
        };
        s += &format!(
            "{:<24} {:>6} {:>5} {:>7} {:>8} {:>9.2} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8} {:>7} {:>11}  {}\n",
            r.run.label,
            r.run.mode,
            r.run.concurrency.map_or("-".into(), |c| c.to_string()),
            r.run.rate_hz.map_or("-".into(), |x| format!("{x:.1}")),
            r.frames_ok,
            r.throughput_fps,
            r.latency_ms.p50,
            r.latency_ms.p90,
            r.latency_ms.p99,
            r.latency_ms.max,
            base.map_or("-".into(), |b| ratio(r.throughput_fps, b.throughput_fps)),
            base.map_or("-".into(), |b| ratio(r.latency_ms.p99, b.latency_ms.p99)),
            r.refused_latency_ms.as_ref().map_or("-".into(), |l| format!("{:.1}", l.p99)),
            errors
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info() -> RunInfo {
        RunInfo { label: "t".into(), mode: "closed".into(), concurrency: Some(1), rate_hz: None, targets: vec![], points: 10 }
    }

    #[test]
    fn quantiles_and_throughput_from_known_latencies() {
        let mut r = Recorder::new();
        // 1..=100 ms: p50 = 50, p90 = 90, p99 = 99, max = 100 (within 0.1 %).
        for ms in 1..=100u64 {
            r.ok(Duration::from_millis(ms));
        }
        r.error(Some(Code::Unavailable), Duration::from_millis(5));
        r.error(Some(Code::Unavailable), Duration::from_millis(5));
        r.error(None, Duration::from_millis(5));
        for ms in [1u64, 2, 3] {
            r.error(Some(Code::ResourceExhausted), Duration::from_millis(ms));
        }
        let rep = r.finish(info(), Duration::from_secs(4));
        let near = |a: f64, b: f64| (a - b).abs() <= b * 1e-3 + 1e-9;
        assert!(near(rep.latency_ms.p50, 50.0), "{}", rep.latency_ms.p50);
        assert!(near(rep.latency_ms.p90, 90.0));
        assert!(near(rep.latency_ms.p99, 99.0));
        assert!(near(rep.latency_ms.max, 100.0));
        assert!(near(rep.latency_ms.mean, 50.5));
        assert_eq!(rep.throughput_fps, 25.0);
        assert_eq!(rep.frames_failed, 6);
        // Only refusals are in the refusal histogram.
        let refused = rep.refused_latency_ms.as_ref().unwrap();
        assert!(near(refused.max, 3.0) && near(refused.mean, 2.0), "{refused:?}");
        assert_eq!(rep.errors.get("UNAVAILABLE"), Some(&2));
        assert_eq!(rep.errors.get("CLIENT"), Some(&1));
        let json = serde_json::to_value(&rep).unwrap();
        assert_eq!(json["mode"], "closed");
        assert_eq!(json["latency_ms"]["max"].as_f64().map(|m| near(m, 100.0)), Some(true));
    }

    #[test]
    fn table_shows_ratios_to_the_first_run() {
        let mut a = Recorder::new();
        let mut b = Recorder::new();
        for _ in 0..10 {
            a.ok(Duration::from_millis(10));
            b.ok(Duration::from_millis(20));
        }
        let reps = [a.finish(info(), Duration::from_secs(10)), b.finish(info(), Duration::from_secs(5))];
        let t = table(&reps);
        let last = t.lines().last().unwrap();
        assert!(last.contains(" 2.00 "), "throughput ratio 2: {last}");
    }
}
