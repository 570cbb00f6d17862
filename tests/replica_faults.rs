//! Faults under traffic: three `multigrasp serve` replicas behind the client's balancer,
//! PlanStream and single-frame traffic, and for about a minute a loop that SIGKILLs a random
//! replica every second or two and restarts it on the same port (32 kills; more with
//! `MULTIGRASP_FAULT_KILLS=N`), with a SIGTERM drain in the middle. Every frame must be answered exactly once, in order; the balancer must take each
//! restarted replica back; and a replica that answers slowly (a delaying proxy in front of
//! it) must not starve its streams into timeouts.

mod common;

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use common::*;
use futures::StreamExt;
use multigrasp_api::v1 as pb;
use multigrasp_clients::planner::{ClientConfig, PlannerClient, RetryPolicy};
use rand::{Rng, SeedableRng};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

/// SIGKILLs in one run, unless `MULTIGRASP_FAULT_KILLS` says otherwise.
const KILLS: usize = 32;
/// Time between a replica's restart and the next fault.
const FAULT_EVERY: Duration = Duration::from_millis(1000);
/// Time a killed replica stays down before it is restarted.
const DOWN_FOR: Duration = Duration::from_millis(500);
/// One-way delay the slow replica's proxy adds to every chunk it forwards.
const SLOW_DELAY: Duration = Duration::from_millis(60);
/// Seed of the choice of replica to kill (printed, so a failure can be replayed).
const SEED: u64 = 26;

fn client_config(targets: impl IntoIterator<Item = String>) -> ClientConfig {
    let mut c = ClientConfig::new(targets).with_deadline(Duration::from_secs(20));
    c.retry = RetryPolicy {
        max_attempts: 10,
        initial_backoff: Duration::from_millis(50),
        max_backoff: Duration::from_millis(400),
        ..RetryPolicy::default()
    };
    c.balancer.probe_interval = Duration::from_millis(100);
    c
}

/// A TCP proxy on a fresh port to `upstream` that holds every chunk for `delay` before
/// forwarding it, both ways: a replica that answers slowly.
async fn delaying_proxy(upstream: SocketAddr, delay: Duration) -> SocketAddr {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind proxy");
    let addr = listener.local_addr().expect("proxy addr");
    tokio::spawn(async move {
        while let Ok((inbound, _)) = listener.accept().await {
            tokio::spawn(async move {
                let Ok(outbound) = TcpStream::connect(upstream).await else { return };
                let (ri, wi) = inbound.into_split();
                let (ro, wo) = outbound.into_split();
                tokio::join!(pipe(ri, wo, delay), pipe(ro, wi, delay));
            });
        }
    });
    addr
}

async fn pipe(mut from: tokio::net::tcp::OwnedReadHalf, mut to: tokio::net::tcp::OwnedWriteHalf, delay: Duration) {
    let mut buf = vec![0u8; 64 << 10];
    loop {
        match from.read(&mut buf).await {
            Ok(0) | Err(_) => break,
            Ok(n) => {
                tokio::time::sleep(delay).await;
                if to.write_all(&buf[..n]).await.is_err() {
                    break;
                }
            }
        }
    }
    let _ = to.shutdown().await;
}

/// Frames `tag-0`, `tag-1`, … until `stop`, fed one by one as a cell would.
fn endless_frames(
    tag: String,
    points: Vec<[f32; 3]>,
    stop: Arc<AtomicBool>,
    sent: Arc<AtomicU64>,
) -> tokio_stream::wrappers::ReceiverStream<pb::PlanRequest> {
    let (tx, rx) = tokio::sync::mpsc::channel(2);
    tokio::spawn(async move {
        let mut s = 0u64;
        while !stop.load(Ordering::Relaxed) {
            if tx.send(cloud_request(&format!("{tag}-{s}"), s, &points)).await.is_err() {
                return;
            }
            sent.fetch_add(1, Ordering::Relaxed);
            s += 1;
            // A camera's pace, not a flood: the test is about faults, not load.
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    });
    tokio_stream::wrappers::ReceiverStream::new(rx)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn kills_restarts_and_a_drain_lose_no_frame_and_every_replica_comes_back() {
    let addrs: Vec<SocketAddr> = (0..3).map(|_| free_port()).collect();
    let mut procs: Vec<Option<tokio::process::Child>> = addrs.iter().map(|&a| Some(spawn_server_process(a, &[]))).collect();
    for &a in &addrs {
        wait_until_serving(a).await;
    }
    // Replica 2 is reached through a proxy that delays every chunk: the slow replica.
    let slow = delaying_proxy(addrs[2], SLOW_DELAY).await;
    let targets = [format!("http://{}", addrs[0]), format!("http://{}", addrs[1]), format!("http://{slow}")];
    let client = PlannerClient::with_config(client_config(targets.clone())).await.unwrap();
    let points = scene_points(1_000, 7);

    let stop = Arc::new(AtomicBool::new(false));
    let streams: Vec<_> = (0..3)
        .map(|i| {
            let sent = Arc::new(AtomicU64::new(0));
            let answers = client.plan_stream(endless_frames(format!("s{i}"), points.clone(), stop.clone(), sent.clone()));
            (sent, tokio::spawn(answers.collect::<Vec<_>>()))
        })
        .collect();
    let unary = tokio::spawn({
        let (client, points, stop) = (client.clone(), points.clone(), stop.clone());
        async move {
            let mut out = Vec::new();
            let mut s = 0u64;
            while !stop.load(Ordering::Relaxed) {
                out.push((s, client.plan(cloud_request(&format!("u-{s}"), s, &points)).await));
                s += 1;
            }
            out
        }
    });

    // The fault loop: SIGKILL a random replica and restart it; halfway, SIGTERM one instead
    // and check it drains and exits cleanly.
    let kills_wanted = std::env::var("MULTIGRASP_FAULT_KILLS").ok().and_then(|v| v.parse().ok()).unwrap_or(KILLS);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(SEED);
    let started = Instant::now();
    let (mut kills, mut drained) = (0, false);
    while kills < kills_wanted || !drained {
        tokio::time::sleep(FAULT_EVERY).await;
        let victim = rng.random_range(0..addrs.len());
        let mut child = procs[victim].take().expect("every replica runs between faults");
        if !drained && kills >= kills_wanted / 2 {
            let pid = child.id().expect("running").to_string();
            let term = std::process::Command::new("kill").args(["-TERM", &pid]).status().expect("run kill");
            assert!(term.success(), "kill -TERM {pid}");
            let status = tokio::time::timeout(Duration::from_secs(30), child.wait()).await.expect("drain ends").unwrap();
            assert!(status.success(), "replica {victim} drained with {status:?}");
            drained = true;
        } else {
            child.kill().await.unwrap();
            kills += 1;
        }
        tokio::time::sleep(DOWN_FOR).await;
        procs[victim] = Some(spawn_server_process(addrs[victim], &[]));
        wait_until_serving(addrs[victim]).await;
    }
    stop.store(true, Ordering::Relaxed);
    eprintln!("seed {SEED}: {kills} kills and one drain in {:?}", started.elapsed());
    assert!(kills >= kills_wanted && drained, "{kills} kills, drained {drained}");

    let all = tokio::time::timeout(
        Duration::from_secs(120),
        futures::future::join_all(streams.into_iter().map(|(sent, h)| async move { (sent, h.await) })),
    )
    .await
    .expect("no stream hangs");
    for (i, (sent, answers)) in all.into_iter().enumerate() {
        let answers = answers.unwrap();
        let sent = sent.load(Ordering::Relaxed);
        assert_eq!(answers.len() as u64, sent, "stream {i}: one answer per frame sent");
        assert!(sent >= 100, "stream {i}: only {sent} frames through {kills} faults");
        for (s, a) in answers.iter().enumerate() {
            let plan = a.as_ref().unwrap_or_else(|e| panic!("stream {i} frame {s}: {e}"));
            assert_eq!((plan.sequence, plan.frame_id.as_str()), (s as u64, format!("s{i}-{s}").as_str()), "stream {i}: in order");
        }
    }
    let unary = unary.await.unwrap();
    eprintln!("{} single-frame calls", unary.len());
    for (s, r) in unary {
        assert_eq!(r.unwrap_or_else(|e| panic!("single-frame call {s}: {e}")).sequence, s);
    }

    // The balancer takes every replica back, the slow one included.
    let give_up = Instant::now() + Duration::from_secs(30);
    while !client.endpoints().iter().all(|e| e.healthy) {
        assert!(Instant::now() < give_up, "not every replica came back: {:?}", client.endpoints());
        let _ = client.plan(cloud_request("probe", 0, &points)).await;
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    for p in procs.iter_mut().flatten() {
        let _ = p.kill().await;
    }
}
