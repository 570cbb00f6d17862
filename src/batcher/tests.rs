//! Every batching rule, against a fake planner whose compute the test controls.

use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use multigrasp_geometry::grasp::GripperKind;

use super::*;
use crate::frame::{PlanOptions, SwitchingPolicy};
use crate::plan::{StageTimings, Switching};

/// Holds the worker inside a frame named "block" until the test opens it.
#[derive(Default)]
struct Gate {
    open: Mutex<bool>,
    cv: Condvar,
    entered: Mutex<bool>,
    entered_cv: Condvar,
}

impl Gate {
    fn wait_open(&self) {
        {
            *self.entered.lock().unwrap() = true;
            self.entered_cv.notify_all();
        }
        let mut open = self.open.lock().unwrap();
        while !*open {
            open = self.cv.wait(open).unwrap();
        }
    }
    fn wait_entered(&self) {
        let mut e = self.entered.lock().unwrap();
        while !*e {
            e = self.entered_cv.wait(e).unwrap();
        }
    }
    fn release(&self) {
        *self.open.lock().unwrap() = true;
        self.cv.notify_all();
    }
}

struct FakePlanner {
    batches: Arc<Mutex<Vec<Vec<String>>>>,
    gate: Arc<Gate>,
}

impl Planner for FakePlanner {
    fn info(&self) -> PlannerInfo {
        PlannerInfo {
            name: "fake".into(),
            version: "0".into(),
            parameter_count: 0,
            grippers: vec![GripperKind::Parallel],
            weights_sha256: None,
            has_selector: false,
            default_switching: SwitchingPolicy::None,
            sample_points: 1,
            provenance: "test".into(),
        }
    }

    fn plan_batch(&mut self, batch: &[BatchItem<'_>]) -> Vec<Result<PlanOutcome, PlanError>> {
        let ids: Vec<String> = batch.iter().map(|b| b.frame.frame_id.clone()).collect();
        self.batches.lock().unwrap().push(ids.clone());
        if ids.iter().any(|id| id == "block") {
            self.gate.wait_open();
        }
        if ids.iter().any(|id| id == "panic") {
            panic!("fake planner told to panic");
        }
        batch.iter().map(|_| Ok(empty_outcome())).collect()
    }
}

fn empty_outcome() -> PlanOutcome {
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

fn frame(id: &str) -> Frame {
    Frame {
        frame_id: id.into(),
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

struct Harness {
    batcher: Arc<Batcher>,
    batches: Arc<Mutex<Vec<Vec<String>>>>,
    gate: Arc<Gate>,
}

fn harness(max_batch_size: usize, max_queue_delay: Duration, queue_capacity: usize) -> Harness {
    let batches = Arc::new(Mutex::new(Vec::new()));
    let gate = Arc::new(Gate::default());
    let planner = FakePlanner { batches: batches.clone(), gate: gate.clone() };
    let config = BatcherConfig { max_batch_size, max_queue_delay_us: max_queue_delay.as_micros() as u64, queue_capacity };
    Harness { batcher: Arc::new(Batcher::start(Box::new(planner), config).unwrap()), batches, gate }
}

impl Harness {
    fn spawn(&self, id: &str, deadline: Option<Instant>) -> tokio::task::JoinHandle<Result<Planned, PlanError>> {
        let b = self.batcher.clone();
        let f = frame(id);
        tokio::spawn(async move { b.submit(f, deadline, EventSink::disabled()).await })
    }

    /// Starts a "block" frame and waits until the worker is stuck in it.
    async fn block_worker(&self) -> tokio::task::JoinHandle<Result<Planned, PlanError>> {
        let h = self.spawn("block", None);
        let gate = self.gate.clone();
        tokio::task::spawn_blocking(move || gate.wait_entered()).await.unwrap();
        h
    }

    /// Waits until `n` frames sit in the queue.
    async fn wait_queued(&self, n: usize) {
        while self.batcher.queue_depth() < n {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    }

    fn batches(&self) -> Vec<Vec<String>> {
        self.batches.lock().unwrap().clone()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn queued_frames_form_full_batches_in_fifo_order() {
    // A 30 s queue delay: full batches must not wait for it.
    let queue_delay = Duration::from_secs(30);
    let h = harness(2, queue_delay, 16);
    // "block" and "x" fill the first batch at once, which then holds the worker.
    let blocked = h.spawn("block", None);
    let companion = h.spawn("x", None);
    let gate = h.gate.clone();
    tokio::task::spawn_blocking(move || gate.wait_entered()).await.unwrap();
    let mut handles = Vec::new();
    for id in ["a", "b", "c", "d"] {
        handles.push(h.spawn(id, None));
        h.wait_queued(handles.len()).await;
    }
    let started = Instant::now();
    h.gate.release();
    blocked.await.unwrap().unwrap();
    companion.await.unwrap().unwrap();
    for handle in handles {
        assert_eq!(handle.await.unwrap().unwrap().batch_size, 2);
    }
    // Far below one queue delay, however busy the machine: no batch waited for it.
    assert!(started.elapsed() < queue_delay / 3, "{:?}", started.elapsed());
    let mut batches = h.batches();
    // "block" and "x" are spawned together and race into the queue; the order under test is
    // that of the frames queued behind them.
    batches[0].sort();
    assert_eq!(batches, vec![vec!["block", "x"], vec!["a", "b"], vec!["c", "d"]]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lone_frame_waits_at_most_the_queue_delay() {
    let h = harness(8, Duration::from_millis(30), 16);
    let started = Instant::now();
    let planned = h.spawn("solo", None).await.unwrap().unwrap();
    assert_eq!(planned.batch_size, 1);
    assert!(started.elapsed() >= Duration::from_millis(30));
    assert!(planned.queue_wait >= Duration::from_millis(29));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_arriving_within_the_delay_share_a_batch() {
    // "a" waits for company; the batch closes when "b" fills it, so the long delay (room for
    // a slow, shared machine between the two spawns) costs the test nothing.
    let h = harness(2, Duration::from_secs(30), 16);
    let a = h.spawn("a", None);
    tokio::time::sleep(Duration::from_millis(20)).await;
    let b = h.spawn("b", None);
    assert_eq!(a.await.unwrap().unwrap().batch_size, 2);
    assert_eq!(b.await.unwrap().unwrap().batch_size, 2);
    assert_eq!(h.batches(), vec![vec!["a".to_string(), "b".to_string()]]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_queue_refuses_at_once() {
    let h = harness(1, Duration::ZERO, 2);
    let blocked = h.block_worker().await;
    let q1 = h.spawn("q1", None);
    let q2 = h.spawn("q2", None);
    h.wait_queued(2).await;
    // The worker stays blocked until the gate opens below, so a submit that waited for room
    // instead of refusing would never return: a generous timeout tells the two apart.
    let refused = tokio::time::timeout(Duration::from_secs(30), h.spawn("q3", None))
        .await
        .expect("a full queue must refuse, not wait for room")
        .unwrap();
    assert_eq!(refused.unwrap_err(), PlanError::QueueFull { capacity: 2 });
    h.gate.release();
    blocked.await.unwrap().unwrap();
    q1.await.unwrap().unwrap();
    q2.await.unwrap().unwrap();
    assert!(!h.batches().concat().contains(&"q3".to_string()));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frame_past_its_deadline_is_never_computed() {
    let h = harness(1, Duration::ZERO, 8);
    let blocked = h.block_worker().await;
    let late = h.spawn("late", Some(Instant::now() + Duration::from_millis(20)));
    let fine = h.spawn("fine", Some(Instant::now() + Duration::from_secs(60)));
    h.wait_queued(2).await;
    tokio::time::sleep(Duration::from_millis(40)).await;
    h.gate.release();
    blocked.await.unwrap().unwrap();
    assert!(matches!(late.await.unwrap(), Err(PlanError::DeadlineExceeded(_))));
    fine.await.unwrap().unwrap();
    let computed = h.batches().concat();
    assert!(!computed.contains(&"late".to_string()), "{computed:?}");
    assert!(computed.contains(&"fine".to_string()));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_expired_deadline_is_refused_before_queueing() {
    let h = harness(1, Duration::ZERO, 8);
    let past = Instant::now() - Duration::from_millis(1);
    let err = h.spawn("past", Some(past)).await.unwrap().unwrap_err();
    assert!(matches!(err, PlanError::DeadlineExceeded(_)));
    assert!(h.batches().is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cancelled_frames_are_dropped_before_compute() {
    let h = harness(4, Duration::ZERO, 8);
    let blocked = h.block_worker().await;
    let cancelled = h.spawn("cancelled", None);
    let kept = h.spawn("kept", None);
    h.wait_queued(2).await;
    cancelled.abort();
    let _ = cancelled.await;
    h.gate.release();
    blocked.await.unwrap().unwrap();
    kept.await.unwrap().unwrap();
    let computed = h.batches().concat();
    assert!(!computed.contains(&"cancelled".to_string()), "{computed:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_panic_fails_its_batch_and_the_worker_carries_on() {
    // The two frames fill a batch of 2 whenever the second arrives; "after" then waits out
    // the (short) delay alone.
    let h = harness(2, Duration::from_secs(2), 8);
    let a = h.spawn("panic", None);
    let b = h.spawn("neighbour", None);
    for r in [a.await.unwrap(), b.await.unwrap()] {
        match r {
            Err(PlanError::Internal(msg)) => assert!(msg.contains("panicked"), "{msg}"),
            other => panic!("expected Internal, got {other:?}"),
        }
    }
    let after = h.spawn("after", None).await.unwrap().unwrap();
    assert_eq!(after.batch_size, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn draining_refuses_new_frames_but_finishes_queued_ones() {
    let h = harness(1, Duration::ZERO, 8);
    let blocked = h.block_worker().await;
    let queued = h.spawn("queued", None);
    h.wait_queued(1).await;
    h.batcher.start_draining();
    let refused = h.spawn("refused", None).await.unwrap();
    assert_eq!(refused.unwrap_err(), PlanError::ShuttingDown);
    h.gate.release();
    blocked.await.unwrap().unwrap();
    queued.await.unwrap().unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn many_concurrent_frames_are_each_answered_once() {
    let h = harness(4, Duration::from_millis(1), 256);
    let handles: Vec<_> = (0..200).map(|i| h.spawn(&format!("f{i}"), None)).collect();
    for handle in handles {
        handle.await.unwrap().unwrap();
    }
    // Per frame, how often the planner computed it: exactly once each, none left out, no
    // frame computed (and so answered) a second time in another batch.
    let mut times_computed: std::collections::BTreeMap<String, usize> = (0..200).map(|i| (format!("f{i}"), 0)).collect();
    for id in h.batches().concat() {
        *times_computed.get_mut(&id).unwrap_or_else(|| panic!("computed a frame never sent: {id}")) += 1;
    }
    let wrong: Vec<_> = times_computed.iter().filter(|&(_, &n)| n != 1).collect();
    assert!(wrong.is_empty(), "frames not computed exactly once: {wrong:?}");
    assert!(h.batches().iter().all(|b| b.len() <= 4));
}
