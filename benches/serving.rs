//! Serving benchmarks (a bench binary, not a test):
//! 1. batcher overhead: a frame through the batcher vs the same planner called directly;
//! 2. end to end over gRPC on loopback with the analytic planner: batched (max batch 4)
//!    vs unbatched (max batch 1), at several client concurrencies, in the same run.
//!
//! cargo bench -p multigrasp --bench serving [-- --frames N --points N]

use std::sync::Arc;
use std::time::Instant;

use futures::StreamExt;
use hdrhistogram::Histogram;
use multigrasp::batcher::Batcher;
use multigrasp::config::{BatcherConfig, Config};
use multigrasp::error::PlanError;
use multigrasp::frame::{Frame, PlanOptions, SwitchingPolicy};
use multigrasp::plan::{EventSink, PlanOutcome, StageTimings, Switching};
use multigrasp::planner::{BatchItem, Planner, PlannerInfo, build_planner};
use multigrasp_api::v1 as pb;
use multigrasp_api::v1::grasp_planner_client::GraspPlannerClient;
use multigrasp_geometry::grasp::GripperKind;

/// A planner that does no work, so that only the batcher's cost is measured.
struct NoopPlanner;

impl Planner for NoopPlanner {
    fn info(&self) -> PlannerInfo {
        PlannerInfo {
            name: "noop".into(),
            version: "0".into(),
            parameter_count: 0,
            grippers: vec![GripperKind::Parallel],
            weights_sha256: None,
            has_selector: false,
            default_switching: SwitchingPolicy::None,
            sample_points: 1,
            provenance: "bench".into(),
        }
    }
    fn plan_batch(&mut self, batch: &[BatchItem<'_>]) -> Vec<Result<PlanOutcome, PlanError>> {
        batch.iter().map(|_| Ok(noop_outcome())).collect()
    }
}

fn noop_outcome() -> PlanOutcome {
    PlanOutcome {
        parallel: vec![],
        vacuum: vec![],
        switching: Switching { policy: SwitchingPolicy::None, instances: vec![], ranked_picks: vec![] },
        maps: None,
        used_points: 0,
        safety: Default::default(),
        timings: StageTimings::default(),
    }
}

fn tiny_frame() -> Frame {
    Frame {
        frame_id: "bench".into(),
        sequence: 0,
        points: vec![[0.0, 0.0, 0.5]],
        input_points: 1,
        dropped_points: 0,
        camera_to_base: None,
        camera: None,
        known_supports: Vec::new(),
        workspace: None,
        options: PlanOptions::with_defaults(10),
    }
}

fn arg(name: &str, default: usize) -> usize {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn micros(h: &Histogram<u64>, q: f64) -> f64 {
    h.value_at_quantile(q) as f64
}

async fn batcher_overhead(n: usize) {
    let mut direct = Histogram::<u64>::new(3).expect("histogram");
    let mut planner = NoopPlanner;
    let frame = tiny_frame();
    let sink = EventSink::disabled();
    for _ in 0..n {
        let t = Instant::now();
        let r = planner.plan_batch(&[BatchItem { frame: &frame, events: &sink }]);
        std::hint::black_box(r);
        direct.record(t.elapsed().as_nanos() as u64).ok();
    }
    let batcher = Batcher::start(Box::new(NoopPlanner), BatcherConfig { max_batch_size: 1, max_queue_delay_us: 0, queue_capacity: 64 })
        .expect("batcher");
    let mut through = Histogram::<u64>::new(3).expect("histogram");
    for _ in 0..n {
        let t = Instant::now();
        let r = batcher.submit(tiny_frame(), None, EventSink::disabled()).await;
        std::hint::black_box(r.is_ok());
        through.record(t.elapsed().as_nanos() as u64).ok();
    }
    println!("## Batcher overhead ({n} sequential frames, no-op planner)");
    println!("| path | p50 µs | p99 µs |");
    println!("|---|---|---|");
    println!("| direct call | {:.2} | {:.2} |", micros(&direct, 0.5) / 1e3, micros(&direct, 0.99) / 1e3);
    println!("| through the batcher | {:.2} | {:.2} |", micros(&through, 0.5) / 1e3, micros(&through, 0.99) / 1e3);
    println!("| overhead (batcher − direct) | {:.2} | |", (micros(&through, 0.5) - micros(&direct, 0.5)) / 1e3);
    println!();
}

struct RunResult {
    throughput: f64,
    p50_ms: f64,
    p99_ms: f64,
    mean_batch: f64,
}

async fn end_to_end(max_batch_size: usize, concurrency: usize, frames_per_client: usize, points: &Arc<Vec<u8>>) -> RunResult {
    let mut config = Config::default();
    config.server.listen = "127.0.0.1:0".parse().expect("addr");
    config.server.metrics_enabled = false;
    config.batcher.max_batch_size = max_batch_size;
    config.batcher.queue_capacity = 256;
    let server = multigrasp::server::start(&config, build_planner(&config).expect("planner")).await.expect("server");
    let addr = server.addr;
    let started = Instant::now();
    let mut tasks = Vec::new();
    for c in 0..concurrency {
        let points = points.clone();
        tasks.push(tokio::spawn(async move {
            let mut client =
                GraspPlannerClient::connect(format!("http://{addr}")).await.expect("connect").max_decoding_message_size(64 << 20);
            let mut hist = Histogram::<u64>::new(3).expect("histogram");
            let mut batch_sum = 0usize;
            // One frame in flight per client: latency is the cell's request→answer time.
            for s in 0..frames_per_client {
                let req = pb::PlanRequest {
                    frame_id: format!("c{c}"),
                    sequence: s as u64,
                    input: Some(pb::plan_request::Input::Cloud(pb::PointCloud {
                        xyz_le_f32: points.as_ref().clone(),
                        ..Default::default()
                    })),
                    ..Default::default()
                };
                let t = Instant::now();
                let mut stream = client.plan(req).await.expect("plan").into_inner();
                while let Some(ev) = stream.next().await {
                    if let Some(pb::plan_event::Event::Summary(sm)) = ev.expect("event").event {
                        batch_sum += sm.batch_size as usize;
                    }
                }
                hist.record(t.elapsed().as_micros() as u64).ok();
            }
            (hist, batch_sum)
        }));
    }
    let mut all = Histogram::<u64>::new(3).expect("histogram");
    let mut batch_sum = 0;
    for t in tasks {
        let (h, b) = t.await.expect("client");
        all.add(&h).ok();
        batch_sum += b;
    }
    let elapsed = started.elapsed();
    server.shutdown().await.expect("shutdown");
    let total = (concurrency * frames_per_client) as f64;
    RunResult {
        throughput: total / elapsed.as_secs_f64(),
        p50_ms: all.value_at_quantile(0.5) as f64 / 1e3,
        p99_ms: all.value_at_quantile(0.99) as f64 / 1e3,
        mean_batch: batch_sum as f64 / total,
    }
}

fn main() {
    let frames = arg("--frames", 24);
    let n_points = arg("--points", 20_000);
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().expect("runtime");
    runtime.block_on(async {
        batcher_overhead(20_000).await;
        let scene = multigrasp_geometry::synthetic::tabletop_scene(n_points, 0.0005, 0).expect("scene");
        let bytes: Vec<u8> = scene.points.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
        let bytes = Arc::new(bytes);
        println!("## End to end, analytic planner, {n_points}-point synthetic frames, {frames} frames per client");
        println!("| clients | max batch | frames/s | p50 ms | p99 ms | mean batch | throughput vs unbatched |");
        println!("|---|---|---|---|---|---|---|");
        for concurrency in [1usize, 4, 8] {
            let unbatched = end_to_end(1, concurrency, frames, &bytes).await;
            let batched = end_to_end(4, concurrency, frames, &bytes).await;
            for (b, r) in [(1, &unbatched), (4, &batched)] {
                println!(
                    "| {concurrency} | {b} | {:.1} | {:.1} | {:.1} | {:.2} | {:.2}× |",
                    r.throughput,
                    r.p50_ms,
                    r.p99_ms,
                    r.mean_batch,
                    r.throughput / unbatched.throughput
                );
            }
        }
    });
}
