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
    config.batcher.queue_capacity = CLIENTS * multigrasp::api::service::STREAM_PIPELINE_DEPTH;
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
    let mut config = test_config();
    config.batcher.queue_capacity = 2;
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
    let mut ok = 0;
    let mut shed = 0;
    for r in results {
        let (code, took) = r.unwrap();
        match code {
            Code::Ok => ok += 1,
            Code::ResourceExhausted => {
                shed += 1;
                // Refused at once, not after waiting for compute.
                assert!(took < Duration::from_secs(2), "shedding took {took:?}");
            }
            other => panic!("unexpected {other:?}"),
        }
    }
    assert!(ok >= 1 && shed >= 1, "ok {ok}, shed {shed}");
    server.shutdown().await.unwrap();
}
