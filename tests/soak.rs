//! The soak with overload, short: a `multigrasp serve` process (small queue, so overload is
//! cheap to reach) under open-loop and `PlanStream` load at 2× and 4× its measured capacity.
//! `MULTIGRASP_SOAK_PHASE_S=N` makes each phase N seconds (3 by default);
//! `multigrasp-loadgen --soak SECONDS --server-pid PID` runs the same harness against any server.

mod common;

use std::time::Duration;

use common::*;
use multigrasp_clients::loadgen::{SOAK_STREAM_WINDOW, SoakSpec, soak, soak_table};
use multigrasp_clients::planner::{ClientConfig, PlannerClient};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn overload_is_refused_quickly_and_breaks_nothing() {
    let addr = free_port();
    let mut server =
        spawn_server_process(addr, &[("MULTIGRASP_BATCHER__QUEUE_CAPACITY", "8"), ("MULTIGRASP_BATCHER__MAX_BATCH_SIZE", "2")]);
    wait_until_serving(addr).await;
    let pid = server.id().expect("the server runs");
    let mut config = ClientConfig::new([format!("http://{addr}")]);
    config.stream_window = SOAK_STREAM_WINDOW;
    let client = PlannerClient::with_config(config).await.unwrap();
    let spec = SoakSpec {
        warmup: Duration::from_secs(4),
        phase: Duration::from_secs_f64(std::env::var("MULTIGRASP_SOAK_PHASE_S").ok().and_then(|v| v.parse().ok()).unwrap_or(3.0)),
        factors: vec![2.0, 4.0],
        request: cloud_request("soak", 0, &scene_points(2_000, 21)),
        points: 2_000,
        server_pid: Some(pid),
        // The client shares the server's two cores here: its own scheduling lag under overload
        // counts in the open loop's latencies.
        accepted_p99_margin: 4.0,
    };
    let report = soak(&client, &spec).await.unwrap();
    let table = soak_table(&report);
    eprintln!("{table}");
    assert!(report.violations.is_empty(), "{table}");
    // The report holds what the harness claims to check.
    assert_eq!(report.queue_capacity, 8);
    assert_eq!(report.max_batch_size, 2);
    assert!(report.rss_after_warmup_mib.is_some() && report.rss_after_mib.is_some());
    assert_eq!(report.phases.len(), 4);
    for p in &report.phases {
        if let Some(s) = &p.streams {
            assert!(s.sent > 0 && s.answered == s.sent, "{s:?}");
        }
    }
    server.kill().await.unwrap();
}
