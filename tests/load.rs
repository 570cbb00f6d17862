//! Many cells at once: every frame answered exactly once and in order; with the queue full,
//! the excess is refused quickly and nothing hangs.

mod common;

use std::time::{Duration, Instant};

use common::*;
use futures::StreamExt;
use tonic::Code;

const CLIENTS: usize = 16;
const FRAMES: u64 = 100;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sixteen_streams_of_a_hundred_frames_each_answered_once_in_order() {
    let mut config = test_config();
    // Every frame of every stream in flight fits the queue: nothing may be refused here.
    config.batcher.queue_capacity = CLIENTS * multigrasp::api::STREAM_PIPELINE_DEPTH;
    let server = start_server(&config).await;
    let points = scene_points(1_000, 11);
    let mut tasks = Vec::new();
    for client_id in 0..CLIENTS {
        let addr = server.addr;
        let points = points.clone();
        tasks.push(tokio::spawn(async move {
            let mut c = client(addr).await;
            let frames = (0..FRAMES).map(move |s| cloud_request(&format!("cell{client_id}-{s}"), s, &points));
            let answers = plan_stream_all(&mut c, frames.collect::<Vec<_>>()).await;
            (client_id, answers)
        }));
    }
    let all = tokio::time::timeout(Duration::from_secs(240), futures::future::join_all(tasks)).await.expect("no hang");
    for r in all {
        let (client_id, answers) = r.unwrap();
        assert_eq!(answers.len(), FRAMES as usize, "client {client_id}");
        for (s, a) in answers.iter().enumerate() {
            assert_eq!(a.sequence, s as u64);
            assert_eq!(a.frame_id, format!("cell{client_id}-{s}"));
            assert!(a.error.is_none(), "client {client_id} frame {s}: {:?}", a.error);
        }
    }
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_queue_sheds_load_quickly_and_nothing_hangs() {
    // A queue deep enough that the frames it holds take many computes to clear: the gap
    // between an accepted frame's wait and a refusal is then far above scheduling noise.
    const QUEUE: usize = 8;
    let mut config = test_config();
    config.batcher.queue_capacity = QUEUE;
    config.batcher.max_batch_size = 1;
    let server = start_server(&config).await;
    let points = scene_points(20_000, 12);
    let mut tasks = Vec::new();
    for i in 0..24 {
        let addr = server.addr;
        let req = cloud_request(&format!("burst{i}"), i, &points);
        tasks.push(tokio::spawn(async move {
            let mut c = client(addr).await;
            let started = Instant::now();
            let code = match c.plan(req).await {
                Err(s) => s.code(),
                Ok(r) => {
                    let mut s = r.into_inner();
                    let mut code = Code::Ok;
                    while let Some(ev) = s.next().await {
                        if let Err(st) = ev {
                            code = st.code();
                        }
                    }
                    code
                }
            };
            (code, started.elapsed())
        }));
    }
    let results = tokio::time::timeout(Duration::from_secs(120), futures::future::join_all(tasks)).await.expect("no hang");
    let mut accepted = Vec::new();
    let mut shed = Vec::new();
    for r in results {
        let (code, took) = r.unwrap();
        match code {
            Code::Ok => accepted.push(took),
            Code::ResourceExhausted => shed.push(took),
            other => panic!("unexpected {other:?}"),
        }
    }
    assert!(!accepted.is_empty() && !shed.is_empty(), "ok {}, shed {}", accepted.len(), shed.len());
    // Refused at once, not after waiting for compute. A refusal happens only while QUEUE
    // frames wait behind the one computing, and the last of them is answered QUEUE computes
    // or more after that; a refusal costs sending and decoding its request only. Both times
    // come from the same burst on the same machine, so the slowest refusal comes back before
    // the slowest accepted frame however loaded the machine is, where a fixed bound flakes
    // on a busy one.
    let slowest_accepted = accepted.iter().max().copied().unwrap_or_default();
    let slowest_shed = shed.iter().max().copied().unwrap_or_default();
    assert!(slowest_shed < slowest_accepted, "slowest refusal {slowest_shed:?}, slowest accepted frame {slowest_accepted:?}");
    server.shutdown().await.unwrap();
}
