//! `PlanStream` with failover: frames go to one replica at a time; when it fails (an
//! UNAVAILABLE status or answer, or a lost connection), every frame it had not answered is
//! resent, in order, on the next endpoint, so each frame gets exactly one answer, in order.

use std::collections::VecDeque;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use futures::{Stream, StreamExt};
use multigrasp_api::v1 as pb;
use tokio::sync::mpsc;
use tokio::time::Instant;
use tokio_stream::wrappers::UnboundedReceiverStream;
use tonic::{Code, Status};

use super::backoff;
use super::config::RetryPolicy;
use super::error::{ClientError, normalise};
use super::pool::{Pool, Replica};

/// Answers of a `PlanStream`, one per frame sent, in order: the plan, or why it has none.
pub struct PlanStream {
    rx: mpsc::Receiver<Result<pb::FramePlan, ClientError>>,
}

impl Stream for PlanStream {
    type Item = Result<pb::FramePlan, ClientError>;
    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        self.rx.poll_recv(cx)
    }
}

/// Which `grpc-timeout` a session carries.
#[derive(Clone, Copy, Debug)]
pub(crate) enum WireDeadline {
    /// The first unanswered frame's remaining time (one-frame calls: the server then never
    /// computes a frame nobody waits for).
    FrontFrame,
    /// A limit for the whole stream, or none.
    Whole(Option<Duration>),
}

#[derive(Clone, Debug)]
pub(crate) struct StreamSettings {
    pub deadline: Duration,
    pub wire: WireDeadline,
    pub window: usize,
    pub retry: RetryPolicy,
}

struct Pending {
    req: pb::PlanRequest,
    deadline_at: Instant,
    attempts: u32,
    /// Already answered with DEADLINE_EXCEEDED; a late answer is dropped.
    expired: bool,
}

pub(crate) fn spawn<S>(pool: Arc<Pool>, settings: StreamSettings, frames: S) -> PlanStream
where
    S: Stream<Item = pb::PlanRequest> + Send + 'static,
{
    let (tx, rx) = mpsc::channel(settings.window.max(1));
    tokio::spawn(Driver::new(pool, settings, tx).run(frames));
    PlanStream { rx }
}

/// Is this failure the replica's (go elsewhere) rather than the call's (tell the caller)?
/// UNAVAILABLE is; so are errors with no gRPC status behind them (a reset connection shows
/// as UNKNOWN/INTERNAL/CANCELLED) when the endpoint then fails its health probe.
pub(crate) async fn replica_failed(pool: &Pool, replica: &Replica, status: &Status) -> bool {
    match status.code() {
        Code::Unavailable => true,
        Code::Unknown | Code::Internal | Code::Cancelled => !pool.probe(replica).await,
        _ => false,
    }
}

struct Driver {
    pool: Arc<Pool>,
    settings: StreamSettings,
    out: mpsc::Sender<Result<pb::FramePlan, ClientError>>,
    pending: VecDeque<Pending>,
    /// Consecutive failed sessions, for the backoff.
    failures: u32,
    replica: Option<Arc<Replica>>,
    requests: Option<mpsc::UnboundedSender<pb::PlanRequest>>,
    answers: Option<tonic::Streaming<pb::FramePlan>>,
    avoid: Option<String>,
    reconnect_at: Instant,
    input_done: bool,
}

enum Flow {
    Continue,
    Stop,
}

impl Driver {
    fn new(pool: Arc<Pool>, settings: StreamSettings, out: mpsc::Sender<Result<pb::FramePlan, ClientError>>) -> Self {
        Driver {
            pool,
            settings,
            out,
            pending: VecDeque::new(),
            failures: 0,
            replica: None,
            requests: None,
            answers: None,
            avoid: None,
            reconnect_at: Instant::now(),
            input_done: false,
        }
    }

    async fn run<S: Stream<Item = pb::PlanRequest> + Send + 'static>(mut self, frames: S) {
        let mut frames = Box::pin(frames);
        loop {
            if self.input_done && self.pending.is_empty() {
                return;
            }
            if self.answers.is_none()
                && !self.pending.is_empty()
                && Instant::now() >= self.reconnect_at
                && let Flow::Stop = self.open().await
            {
                return;
            }
            let front_deadline = self.pending.iter().find(|p| !p.expired).map(|p| p.deadline_at);
            let want_input = !self.input_done && self.pending.len() < self.settings.window;
            let reconnecting = self.answers.is_none() && !self.pending.is_empty();
            let reconnect_at = self.reconnect_at;
            let answers = &mut self.answers;
            let flow = tokio::select! {
                biased;
                ans = async { match answers.as_mut() { Some(a) => a.message().await, None => std::future::pending().await } } => {
                    self.on_answer(ans).await
                }
                req = frames.next(), if want_input => {
                    self.on_input(req);
                    Flow::Continue
                }
                _ = sleep_until_opt(front_deadline) => self.on_deadline().await,
                _ = tokio::time::sleep_until(reconnect_at), if reconnecting => Flow::Continue,
                _ = self.out.closed() => Flow::Stop,
            };
            if let Flow::Stop = flow {
                return;
            }
        }
    }

    fn on_input(&mut self, req: Option<pb::PlanRequest>) {
        match req {
            Some(req) => {
                if let Some(tx) = &self.requests {
                    // A closed session shows up on the answer side and is then retried.
                    let _ = tx.send(req.clone());
                }
                self.pending.push_back(Pending { req, deadline_at: Instant::now() + self.settings.deadline, attempts: 0, expired: false });
            }
            None => {
                self.input_done = true;
                // Half-closing the request side lets the server end the answers.
                self.requests = None;
            }
        }
    }

    async fn emit(&mut self, item: Result<pb::FramePlan, ClientError>) -> Flow {
        if self.out.send(item).await.is_err() { Flow::Stop } else { Flow::Continue }
    }

    async fn open(&mut self) -> Flow {
        self.pending.retain(|p| !p.expired);
        if self.pending.is_empty() {
            return Flow::Continue;
        }
        let replica = match self.pool.pick(self.avoid.as_deref()) {
            Ok(r) => r,
            Err(e) => return self.fail_everything(e).await,
        };
        let (tx, rx) = mpsc::unbounded_channel();
        for p in &self.pending {
            let _ = tx.send(p.req.clone());
        }
        let now = Instant::now();
        let front = self.pending.front().map_or(now, |p| p.deadline_at);
        let timeout = match self.settings.wire {
            WireDeadline::FrontFrame => Some(front.saturating_duration_since(now)),
            WireDeadline::Whole(d) => d,
        };
        let request = self.pool.request(UnboundedReceiverStream::new(rx), timeout);
        let mut planner = replica.planner.clone();
        // Response headers must come before the first frame's deadline.
        let opened = tokio::time::timeout_at(front, planner.plan_stream(request)).await;
        match opened {
            Ok(Ok(resp)) => {
                self.answers = Some(resp.into_inner());
                self.requests = if self.input_done { None } else { Some(tx) };
                self.replica = Some(replica);
                Flow::Continue
            }
            Ok(Err(status)) => {
                let status = normalise(status);
                if replica_failed(&self.pool, &replica, &status).await {
                    self.replica = Some(replica);
                    self.fail_session(&status).await
                } else {
                    self.fail_everything(ClientError::Status(status)).await
                }
            }
            // The first frame's deadline passed before the call was even accepted: that frame
            // is answered now; the endpoint may just be slow, so it stays in rotation.
            Err(_) => self.on_deadline().await,
        }
    }

    async fn on_answer(&mut self, ans: Result<Option<pb::FramePlan>, Status>) -> Flow {
        match ans {
            Ok(Some(plan)) => {
                let Some(p) = self.pending.pop_front() else {
                    return self.fail_everything(ClientError::Status(Status::internal("more answers than frames"))).await;
                };
                if p.expired {
                    return Flow::Continue;
                }
                if plan.frame_id != p.req.frame_id || plan.sequence != p.req.sequence {
                    let msg = format!("answer for {}#{} where {}#{} was due", plan.frame_id, plan.sequence, p.req.frame_id, p.req.sequence);
                    return self.fail_everything(ClientError::Status(Status::internal(msg))).await;
                }
                if let Some(e) = &plan.error
                    && Code::from(e.code) == Code::Unavailable
                {
                    // A draining replica: this frame and those after it go elsewhere.
                    self.pending.push_front(p);
                    return self.fail_session(&Status::unavailable(e.message.clone())).await;
                }
                self.failures = 0;
                if let Some(r) = &self.replica {
                    self.pool.mark_ok(r);
                }
                let item = match plan.error {
                    Some(e) => Err(ClientError::Frame { frame_id: plan.frame_id, code: e.code, message: e.message, field: e.field }),
                    None => Ok(plan),
                };
                self.emit(item).await
            }
            Ok(None) => {
                self.answers = None;
                self.requests = None;
                if self.pending.is_empty() {
                    Flow::Continue
                } else {
                    self.fail_session(&Status::unavailable("stream ended before every frame was answered")).await
                }
            }
            Err(status) => {
                let status = normalise(status);
                let replica = self.replica.clone();
                let theirs = match &replica {
                    Some(r) => replica_failed(&self.pool, r, &status).await,
                    None => false,
                };
                if theirs {
                    self.fail_session(&status).await
                } else if status.code() == Code::DeadlineExceeded && matches!(self.settings.wire, WireDeadline::FrontFrame) {
                    // The wire deadline was the front frame's: that frame expired.
                    self.close_session();
                    self.on_deadline().await
                } else {
                    self.fail_everything(ClientError::Status(status)).await
                }
            }
        }
    }

    /// The first unanswered frame's deadline passed: it is answered DEADLINE_EXCEEDED now.
    async fn on_deadline(&mut self) -> Flow {
        let Some(p) = self.pending.iter_mut().find(|p| !p.expired) else { return Flow::Continue };
        p.expired = true;
        let what = format!("frame {}#{}", p.req.frame_id, p.req.sequence);
        if self.pending.iter().all(|p| p.expired) {
            // Nothing left to wait for on this session: start clean with the next frame.
            self.close_session();
            self.pending.clear();
        }
        self.emit(Err(ClientError::deadline(&what, self.settings.deadline))).await
    }

    fn close_session(&mut self) {
        self.answers = None;
        self.requests = None;
    }

    /// The replica failed: out of rotation, retry the unanswered frames elsewhere after a
    /// backoff; frames out of attempts are answered with the failure.
    async fn fail_session(&mut self, status: &Status) -> Flow {
        if let Some(r) = self.replica.take() {
            self.pool.mark_failed(&r);
            self.avoid = Some(r.uri.clone());
            tracing::debug!(endpoint = %r.uri, code = ?status.code(), "PlanStream session failed: {}", status.message());
        }
        self.close_session();
        self.failures += 1;
        for p in self.pending.iter_mut().filter(|p| !p.expired) {
            p.attempts += 1;
        }
        // Older frames were in more sessions: the exhausted ones are a prefix.
        while let Some(p) = self.pending.front() {
            if p.expired {
                self.pending.pop_front();
                continue;
            }
            if p.attempts < self.settings.retry.max_attempts {
                break;
            }
            let Some(p) = self.pending.pop_front() else { break };
            let msg = format!("frame {}#{}: {} attempts failed, last: {}", p.req.frame_id, p.req.sequence, p.attempts, status.message());
            if let Flow::Stop = self.emit(Err(ClientError::Status(Status::unavailable(msg)))).await {
                return Flow::Stop;
            }
        }
        let delay = backoff::delay(&self.settings.retry, self.failures, &mut rand::rng());
        self.reconnect_at = Instant::now() + delay;
        Flow::Continue
    }

    /// A failure of the call itself (not retryable): every waiting frame gets it.
    async fn fail_everything(&mut self, err: ClientError) -> Flow {
        let status = match &err {
            ClientError::Status(s) => Status::new(s.code(), s.message().to_string()),
            other => Status::unavailable(other.to_string()),
        };
        if status.code() == Code::Unavailable {
            // e.g. DNS returned no endpoints right now: back off and try again.
            return self.fail_session(&status).await;
        }
        self.close_session();
        let waiting: Vec<Pending> = self.pending.drain(..).filter(|p| !p.expired).collect();
        let mut first = Some(err);
        for _ in waiting {
            let e = first.take().unwrap_or_else(|| ClientError::Status(Status::new(status.code(), status.message().to_string())));
            if let Flow::Stop = self.emit(Err(e)).await {
                return Flow::Stop;
            }
        }
        Flow::Continue
    }
}

async fn sleep_until_opt(t: Option<Instant>) {
    match t {
        Some(t) => tokio::time::sleep_until(t).await,
        None => std::future::pending().await,
    }
}
