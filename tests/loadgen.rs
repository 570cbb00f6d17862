//! `multigrasp-loadgen`'s engine against a real server: both loops count every frame once,
//! and the open loop keeps its arrival schedule.

mod common;

use std::time::Duration;

use common::*;
use multigrasp_clients::loadgen::{LoadSpec, Mode, run};
use multigrasp_clients::planner::{ClientConfig, PlannerClient};

fn spec(mode: Mode, frames: u64) -> LoadSpec {
    LoadSpec {
        mode,
        frames: Some(frames),
        duration: Some(Duration::from_secs(60)),
        warmup_frames: 1,
        request: cloud_request("load", 0, &scene_points(1_000, 9)),
        label: "test".into(),
        points: 1_000,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn closed_and_open_loops_account_for_every_frame() {
    let server = start_server(&test_config()).await;
    let client = PlannerClient::with_config(ClientConfig::new([format!("http://{}", server.addr)])).await.unwrap();

    let closed = run(&client, &spec(Mode::Closed { concurrency: 3 }, 12)).await.unwrap();
    assert_eq!((closed.frames_ok, closed.frames_failed), (12, 0), "{closed:?}");
    assert!(closed.latency_ms.p50 > 0.0 && closed.latency_ms.p50 <= closed.latency_ms.max);

    // 8 frames at 20 Hz: the last is sent 350 ms after the first, whatever the server does.
    let open = run(&client, &spec(Mode::Open { rate_hz: 20.0, max_in_flight: 4 }, 8)).await.unwrap();
    assert_eq!((open.frames_ok, open.frames_failed), (8, 0), "{open:?}");
    assert!(open.elapsed_s >= 0.35, "{}", open.elapsed_s);
    assert_eq!(open.run.rate_hz, Some(20.0));

    // A time bound ends the run too.
    let mut timed = spec(Mode::Closed { concurrency: 1 }, u64::MAX);
    timed.duration = Some(Duration::from_millis(300));
    let timed = run(&client, &timed).await.unwrap();
    assert!(timed.frames_ok >= 1 && timed.elapsed_s < 30.0, "{timed:?}");
    server.shutdown().await.unwrap();
}
