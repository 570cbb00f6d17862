//! The `GraspPlanner` gRPC service: validation, batcher submission, answer streaming.

use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures::{Stream, StreamExt};
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Code, Request, Response, Status, Streaming};
use tracing::Instrument;

use multigrasp_api::v1 as pb;
use multigrasp_api::v1::grasp_planner_server::GraspPlanner;

use super::convert::{self, SummaryFacts};
use super::status::{code_name, frame_error, to_status};
use crate::batcher::{Batcher, Planned};
use crate::config::Limits;
use crate::error::PlanError;
use crate::frame::Frame;
use crate::metrics as m;
use crate::plan::{EventSink, StageEvent};

/// Frames of one `PlanStream` in flight at once, so that a single cell fills batches while
/// its answers still come back in order.
pub const STREAM_PIPELINE_DEPTH: usize = 4;
/// Answers buffered per stream before the server waits for the client to read.
const RESPONSE_BUFFER: usize = 16;

#[derive(Clone)]
pub struct PlannerService {
    batcher: Arc<Batcher>,
    limits: Limits,
    draining: watch::Receiver<bool>,
}

impl PlannerService {
    pub fn new(batcher: Arc<Batcher>, limits: Limits, draining: watch::Receiver<bool>) -> Self {
        PlannerService { batcher, limits, draining }
    }

    fn validate(&self, req: pb::PlanRequest) -> Result<Frame, PlanError> {
        Ok(multigrasp_api::frame_from_request(req, &self.limits, &self.batcher.info().served())?)
    }

    fn facts(&self, planned: &Planned, started: Instant) -> SummaryFacts<'_> {
        SummaryFacts {
            planner: &self.batcher.info().name,
            batch_size: planned.batch_size,
            queue_ms: planned.queue_wait.as_secs_f32() * 1e3,
            total_ms: started.elapsed().as_secs_f32() * 1e3,
        }
    }
}

/// The deadline the client set with `grpc-timeout`, if any.
pub fn request_deadline<T>(req: &Request<T>, received: Instant) -> Option<Instant> {
    let value = req.metadata().get("grpc-timeout")?.to_str().ok()?;
    parse_grpc_timeout(value).map(|d| received + d)
}

/// `grpc-timeout` is at most 8 digits and a unit: H, M, S, m (ms), u (µs), n (ns).
pub fn parse_grpc_timeout(value: &str) -> Option<Duration> {
    // ASCII only: `split_at` below must not cut a multi-byte character (found by fuzzing).
    if value.len() < 2 || value.len() > 9 || !value.is_ascii() {
        return None;
    }
    let (digits, unit) = value.split_at(value.len() - 1);
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n * 3600),
        "M" => Duration::from_secs(n * 60),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

type EventStream = Pin<Box<dyn Stream<Item = Result<pb::PlanEvent, Status>> + Send>>;
type FramePlanStream = Pin<Box<dyn Stream<Item = Result<pb::FramePlan, Status>> + Send>>;

fn event(frame: &Frame, e: pb::plan_event::Event) -> pb::PlanEvent {
    pb::PlanEvent { frame_id: frame.frame_id.clone(), sequence: frame.sequence, event: Some(e) }
}

fn stage_event(frame: &Frame, e: StageEvent) -> pb::PlanEvent {
    let t = frame.camera_to_base.as_ref();
    event(
        frame,
        match e {
            StageEvent::Maps(maps) => pb::plan_event::Event::Maps(convert::maps(&maps)),
            StageEvent::Vacuum(g) => pb::plan_event::Event::VacuumGrasps(convert::grasp_set_vacuum(&g, t)),
            StageEvent::Parallel(g) => pb::plan_event::Event::ParallelGrasps(convert::grasp_set_parallel(&g, t)),
        },
    )
}

/// Tonic reports an oversized request as OUT_OF_RANGE; gRPC's convention (SPEC §6) is
/// RESOURCE_EXHAUSTED.
pub fn normalise_transport_status(s: Status) -> Status {
    if s.code() == Code::OutOfRange && s.message().contains("message length too large") {
        Status::resource_exhausted(format!("request: {}", s.message()))
    } else {
        s
    }
}

#[tonic::async_trait]
impl GraspPlanner for PlannerService {
    type PlanStream = EventStream;
    type PlanStreamStream = FramePlanStream;

    async fn plan(&self, request: Request<pb::PlanRequest>) -> Result<Response<EventStream>, Status> {
        let started = Instant::now();
        let deadline = request_deadline(&request, started);
        let req = request.into_inner();
        let span = tracing::info_span!("plan", frame_id = %req.frame_id, sequence = req.sequence);
        let frame = match span.in_scope(|| self.validate(req)) {
            Ok(f) => f,
            Err(e) => {
                span.in_scope(|| tracing::info!(error = %e, "frame refused"));
                m::request("Plan", code_name(super::status::code(&e)));
                m::frame(e.kind(), started.elapsed());
                return Err(to_status(&e));
            }
        };
        let (tx, rx) = mpsc::channel::<Result<pb::PlanEvent, Status>>(RESPONSE_BUFFER);
        let svc = self.clone();
        tokio::spawn(
            async move {
                let (ev_tx, mut ev_rx) = mpsc::unbounded_channel();
                let submit = svc.batcher.submit(frame.clone(), deadline, EventSink::new(ev_tx));
                tokio::pin!(submit);
                // The deadline bounds the whole call, the streamed answer included (tonic's
                // timeout covers only the response headers, sent at once here).
                let expired = async move {
                    match deadline {
                        Some(d) => tokio::time::sleep_until(d.into()).await,
                        None => std::future::pending().await,
                    }
                };
                tokio::pin!(expired);
                let result = loop {
                    tokio::select! {
                        r = &mut submit => break Some(r),
                        () = &mut expired => break Some(Err(PlanError::deadline_while_planning(started.elapsed()))),
                        Some(e) = ev_rx.recv() => {
                            if tx.send(Ok(stage_event(&frame, e))).await.is_err() { break None; }
                        }
                        _ = tx.closed() => break None,
                    }
                };
                let Some(result) = result else {
                    // The client went away: dropping `submit` cancels the frame.
                    m::request("Plan", "CANCELLED");
                    m::frame("cancelled", started.elapsed());
                    return;
                };
                // Events published just before the result.
                while let Ok(e) = ev_rx.try_recv() {
                    let _ = tx.send(Ok(stage_event(&frame, e))).await;
                }
                match result {
                    Ok(planned) => {
                        let t = frame.camera_to_base.as_ref();
                        let o = &planned.outcome;
                        let _ = tx.send(Ok(event(&frame, pb::plan_event::Event::Switching(convert::switching(&o.switching, t))))).await;
                        let summary = convert::summary(&frame, o, &svc.facts(&planned, started));
                        let _ = tx.send(Ok(event(&frame, pb::plan_event::Event::Summary(summary)))).await;
                        m::request("Plan", "OK");
                        m::frame("ok", started.elapsed());
                    }
                    Err(e) => {
                        tracing::info!(error = %e, "frame failed");
                        m::request("Plan", code_name(super::status::code(&e)));
                        m::frame(e.kind(), started.elapsed());
                        let _ = tx.send(Err(to_status(&e))).await;
                    }
                }
            }
            .instrument(span),
        );
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn plan_stream(&self, request: Request<Streaming<pb::PlanRequest>>) -> Result<Response<FramePlanStream>, Status> {
        let deadline = request_deadline(&request, Instant::now());
        let incoming = request.into_inner();
        let svc = self.clone();
        let mut draining = self.draining.clone();
        // Stop reading new frames once draining: frames already read are still answered,
        // then the stream ends with UNAVAILABLE so the cell resends elsewhere.
        // Set when the drain, not the client, ended the request stream.
        let cut = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let cut_by_drain = cut.clone();
        let until_drain = async move {
            if draining.wait_for(|d| *d).await.is_ok() {
                cut_by_drain.store(true, std::sync::atomic::Ordering::Release);
            }
        };
        let answers = incoming
            .take_until(until_drain)
            .map(move |msg| {
                let svc = svc.clone();
                async move {
                    match msg {
                        Ok(req) => Ok(svc.plan_one(req, deadline).await),
                        Err(status) => Err(normalise_transport_status(status)),
                    }
                }
            })
            .buffered(STREAM_PIPELINE_DEPTH);
        let tail = futures::stream::once(async move {
            if cut.load(std::sync::atomic::Ordering::Acquire) { Some(Err(to_status(&PlanError::ShuttingDown))) } else { None }
        })
        .filter_map(|x| async move { x });
        // End the stream at the first transport error (the client's stream is broken).
        let answers = answers.scan(false, |failed, r| {
            let out = if *failed { None } else { Some(r) };
            if let Some(Err(_)) = &out {
                *failed = true;
            }
            async move { out }
        });
        let stream = answers.chain(tail).inspect(|r| {
            if let Err(s) = r {
                m::request("PlanStream", code_name(s.code()));
            }
        });
        Ok(Response::new(Box::pin(stream)))
    }

    async fn get_model_info(&self, _request: Request<pb::GetModelInfoRequest>) -> Result<Response<pb::ModelInfo>, Status> {
        m::request("GetModelInfo", "OK");
        Ok(Response::new(convert::model_info(self.batcher.info(), &self.limits, self.batcher.config())))
    }
}

impl PlannerService {
    /// One frame of a `PlanStream`: always an answer, an error inside it if need be.
    async fn plan_one(&self, req: pb::PlanRequest, deadline: Option<Instant>) -> pb::FramePlan {
        let started = Instant::now();
        let (frame_id, sequence) = (req.frame_id.clone(), req.sequence);
        let span = tracing::info_span!("plan_stream_frame", frame_id = %frame_id, sequence);
        let result = async {
            let frame = self.validate(req)?;
            let planned = self.batcher.submit(frame.clone(), deadline, EventSink::disabled()).await?;
            Ok::<_, PlanError>(convert::frame_plan(&frame, &planned.outcome, &self.facts(&planned, started)))
        }
        .instrument(span.clone())
        .await;
        match result {
            Ok(plan) => {
                m::frame("ok", started.elapsed());
                plan
            }
            Err(e) => {
                span.in_scope(|| tracing::info!(error = %e, "frame failed"));
                m::frame(e.kind(), started.elapsed());
                pb::FramePlan { frame_id, sequence, error: Some(frame_error(&e)), ..Default::default() }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grpc_timeout_units() {
        assert_eq!(parse_grpc_timeout("100m"), Some(Duration::from_millis(100)));
        assert_eq!(parse_grpc_timeout("2S"), Some(Duration::from_secs(2)));
        assert_eq!(parse_grpc_timeout("1H"), Some(Duration::from_secs(3600)));
        assert_eq!(parse_grpc_timeout("5u"), Some(Duration::from_micros(5)));
        assert_eq!(parse_grpc_timeout("m"), None);
        assert_eq!(parse_grpc_timeout("123456789m"), None);
        assert_eq!(parse_grpc_timeout("10x"), None);
        assert_eq!(parse_grpc_timeout("5µ"), None);
    }
}
