//! Dynamic batcher in front of a [`Planner`] (SPEC §6, after Triton's dynamic batcher).
//!
//! Rules:
//! - a bounded FIFO queue; a frame that does not fit is refused at once (`QueueFull`);
//! - one worker thread owns the planner and takes up to `max_batch_size` frames at a time;
//!   it waits up to `max_queue_delay` after the first frame's arrival, and only while the
//!   queue holds fewer frames than a full batch;
//! - before computing, frames whose caller went away are dropped, and frames whose deadline
//!   has passed or would pass during the expected compute time get `DeadlineExceeded`;
//! - a panic inside the planner fails that batch's frames with `Internal` and the worker
//!   carries on with the next batch.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TryRecvError, TrySendError};
use tokio::sync::oneshot;

use crate::config::BatcherConfig;
use crate::error::PlanError;
use crate::frame::Frame;
use crate::metrics as m;
use crate::plan::{EventSink, PlanOutcome};
use crate::planner::{BatchItem, Planner, PlannerInfo};

/// A computed frame with its batching facts.
#[derive(Debug)]
pub struct Planned {
    pub outcome: PlanOutcome,
    /// Frames computed in the same batch, this one included.
    pub batch_size: usize,
    pub queue_wait: Duration,
    pub compute: Duration,
}

struct Job {
    frame: Frame,
    events: EventSink,
    deadline: Option<Instant>,
    enqueued: Instant,
    reply: oneshot::Sender<Result<Planned, PlanError>>,
}

/// State shared by the handle and the worker.
struct Shared {
    draining: AtomicBool,
    in_flight: AtomicUsize,
    /// Smoothed compute time of one batch, nanoseconds (the deadline check's estimate).
    compute_estimate_ns: AtomicU64,
}

/// Handle to the batcher; cheap to share behind an `Arc`.
pub struct Batcher {
    tx: Sender<Job>,
    config: BatcherConfig,
    info: PlannerInfo,
    shared: Arc<Shared>,
    worker: std::sync::Mutex<Option<JoinHandle<()>>>,
}

/// Weight of the newest batch in the compute-time estimate.
const COMPUTE_ESTIMATE_ALPHA: f64 = 0.2;

impl Batcher {
    /// Starts the worker thread that owns `planner`.
    pub fn start(planner: Box<dyn Planner>, config: BatcherConfig) -> std::io::Result<Batcher> {
        let info = planner.info();
        let capacity = config.queue_capacity.max(1);
        let (tx, rx) = crossbeam_channel::bounded(capacity);
        let shared =
            Arc::new(Shared { draining: AtomicBool::new(false), in_flight: AtomicUsize::new(0), compute_estimate_ns: AtomicU64::new(0) });
        let worker = Worker { planner, rx, config: config.clone(), shared: shared.clone() };
        let handle = std::thread::Builder::new().name("planner-worker".into()).spawn(move || worker.run())?;
        Ok(Batcher { tx, config, info, shared, worker: std::sync::Mutex::new(Some(handle)) })
    }

    pub fn info(&self) -> &PlannerInfo {
        &self.info
    }

    pub fn config(&self) -> &BatcherConfig {
        &self.config
    }

    /// Frames waiting in the queue.
    pub fn queue_depth(&self) -> usize {
        self.tx.len()
    }

    /// Frames submitted and not yet answered.
    pub fn in_flight(&self) -> usize {
        self.shared.in_flight.load(Ordering::Relaxed)
    }

    /// Queues `frame` and waits for its result. Dropping the returned future cancels the
    /// frame: if it has not been computed yet, it never will be.
    pub async fn submit(&self, frame: Frame, deadline: Option<Instant>, events: EventSink) -> Result<Planned, PlanError> {
        if self.shared.draining.load(Ordering::Acquire) {
            return Err(PlanError::ShuttingDown);
        }
        if let Some(d) = deadline
            && d <= Instant::now()
        {
            return Err(PlanError::DeadlineExceeded("the deadline had already passed when the frame arrived".into()));
        }
        let (reply, rx) = oneshot::channel();
        let job = Job { frame, events, deadline, enqueued: Instant::now(), reply };
        match self.tx.try_send(job) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                return Err(PlanError::QueueFull { capacity: self.config.queue_capacity });
            }
            Err(TrySendError::Disconnected(_)) => return Err(PlanError::ShuttingDown),
        }
        let _guard = InFlight::enter(&self.shared);
        m::queue_depth(self.tx.len());
        match rx.await {
            Ok(result) => result,
            // The worker dropped the job without answering: it is gone.
            Err(_) => Err(PlanError::ShuttingDown),
        }
    }

    /// Refuses new frames from now on; queued ones are still computed.
    pub fn start_draining(&self) {
        self.shared.draining.store(true, Ordering::Release);
    }

    pub fn is_draining(&self) -> bool {
        self.shared.draining.load(Ordering::Acquire)
    }
}

impl Drop for Batcher {
    fn drop(&mut self) {
        // Closing the channel ends the worker once the queue is empty. The sender is owned
        // by `self`, so swap in a disconnected one before joining.
        let (closed, _) = crossbeam_channel::bounded(0);
        drop(std::mem::replace(&mut self.tx, closed));
        if let Ok(mut guard) = self.worker.lock()
            && let Some(handle) = guard.take()
        {
            let _ = handle.join();
        }
    }
}

struct InFlight<'a>(&'a Shared);

impl<'a> InFlight<'a> {
    fn enter(shared: &'a Shared) -> Self {
        let n = shared.in_flight.fetch_add(1, Ordering::Relaxed) + 1;
        m::in_flight(n);
        InFlight(shared)
    }
}

impl Drop for InFlight<'_> {
    fn drop(&mut self) {
        let n = self.0.in_flight.fetch_sub(1, Ordering::Relaxed).saturating_sub(1);
        m::in_flight(n);
    }
}

struct Worker {
    planner: Box<dyn Planner>,
    rx: Receiver<Job>,
    config: BatcherConfig,
    shared: Arc<Shared>,
}

impl Worker {
    fn run(mut self) {
        while let Some(batch) = self.next_batch() {
            let batch = self.admit(batch);
            if !batch.is_empty() {
                self.compute(batch);
            }
            m::queue_depth(self.rx.len());
        }
    }

    /// Blocks for the first frame, then gathers a batch by the rules of the module doc.
    /// `None` once the channel is closed and empty.
    fn next_batch(&self) -> Option<Vec<Job>> {
        let first = self.rx.recv().ok()?;
        let max = self.config.max_batch_size.max(1);
        let fill_deadline = first.enqueued + self.config.max_queue_delay();
        let mut batch = Vec::with_capacity(max);
        batch.push(first);
        while batch.len() < max {
            match self.rx.try_recv() {
                Ok(job) => {
                    batch.push(job);
                    continue;
                }
                Err(TryRecvError::Disconnected) => break,
                Err(TryRecvError::Empty) => {}
            }
            let now = Instant::now();
            if now >= fill_deadline {
                break;
            }
            match self.rx.recv_timeout(fill_deadline - now) {
                Ok(job) => batch.push(job),
                Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => break,
            }
        }
        Some(batch)
    }

    /// Drops cancelled frames and fails those that cannot meet their deadline.
    fn admit(&self, batch: Vec<Job>) -> Vec<Job> {
        let now = Instant::now();
        let estimate = Duration::from_nanos(self.shared.compute_estimate_ns.load(Ordering::Relaxed));
        let mut admitted = Vec::with_capacity(batch.len());
        for job in batch {
            if job.reply.is_closed() {
                m::dropped("cancelled");
                continue;
            }
            if let Some(deadline) = job.deadline
                && now + estimate > deadline
            {
                m::dropped("deadline_exceeded");
                let _ = job.reply.send(Err(PlanError::deadline_in_queue(now - job.enqueued)));
                continue;
            }
            admitted.push(job);
        }
        admitted
    }

    fn compute(&mut self, batch: Vec<Job>) {
        let start = Instant::now();
        let n = batch.len();
        m::batch_size(n);
        for job in &batch {
            m::queue_wait(start - job.enqueued);
        }
        let items: Vec<BatchItem<'_>> = batch.iter().map(|j| BatchItem { frame: &j.frame, events: &j.events }).collect();
        let planner = &mut self.planner;
        let results = catch_unwind(AssertUnwindSafe(|| planner.plan_batch(&items)));
        drop(items);
        let compute = start.elapsed();
        m::batch_compute(compute);
        self.update_estimate(compute);
        let results: Vec<Result<PlanOutcome, PlanError>> = match results {
            Ok(r) if r.len() == n => r,
            Ok(r) => {
                let msg = format!("planner returned {} results for a batch of {n}", r.len());
                tracing::error!("{msg}");
                vec![Err(PlanError::Internal(msg)); n]
            }
            Err(panic) => {
                let msg = panic_message(&panic);
                tracing::error!(batch_size = n, "planner panicked: {msg}");
                m::planner_panic();
                vec![Err(PlanError::Internal(format!("planner panicked: {msg}"))); n]
            }
        };
        for (job, result) in batch.into_iter().zip(results) {
            let result = result.map(|outcome| {
                for (stage, d) in &outcome.timings.stages {
                    m::stage_time(stage, *d);
                }
                Planned { outcome, batch_size: n, queue_wait: start - job.enqueued, compute }
            });
            // A caller that went away mid-compute simply does not read its answer.
            let _ = job.reply.send(result);
        }
    }

    fn update_estimate(&self, compute: Duration) {
        let old = self.shared.compute_estimate_ns.load(Ordering::Relaxed) as f64;
        let new = compute.as_nanos() as f64;
        let est = if old == 0.0 { new } else { old + COMPUTE_ESTIMATE_ALPHA * (new - old) };
        self.shared.compute_estimate_ns.store(est as u64, Ordering::Relaxed);
    }
}

fn panic_message(panic: &Box<dyn std::any::Any + Send>) -> String {
    if let Some(s) = panic.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = panic.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown panic payload".into()
    }
}

#[cfg(test)]
mod tests;
