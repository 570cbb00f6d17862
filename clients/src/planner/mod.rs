//! A typed client for `multigrasp.v1.GraspPlanner`: deadlines on every call, retries with
//! backoff on UNAVAILABLE, round robin over several endpoints (fixed or from DNS) with
//! failover, TLS and bearer tokens, packed clouds, and grasps as base-frame poses.

mod backoff;
mod config;
mod error;
mod pool;
mod stream;
pub(crate) mod target;

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use multigrasp_api::v1 as pb;
use multigrasp_geometry::Point;
use tokio::time::Instant;

pub use config::{BalancerConfig, BearerToken, ClientConfig, DEFAULT_MAX_ATTEMPTS, MAX_RESPONSE_BYTES, RetryPolicy, TlsOptions};
pub use error::ClientError;
/// Grasps and poses between the wire and the geometry types: the API crate's, which the
/// server writes its plans with.
pub use multigrasp_api::{grasps, pose};
pub use stream::PlanStream;

use pool::{Pool, Replica};
use stream::{StreamSettings, WireDeadline};

/// Packed clouds on the wire: the API crate's, which the server decodes with.
pub use multigrasp_api::cloud::{pack_xyz, unpack_xyz};

/// A cloud request for `PlanRequest.input`.
pub fn cloud_request(frame_id: &str, sequence: u64, points: &[Point], options: pb::PlanOptions) -> pb::PlanRequest {
    pb::PlanRequest {
        frame_id: frame_id.into(),
        sequence,
        input: Some(pb::plan_request::Input::Cloud(pb::PointCloud { xyz_le_f32: pack_xyz(points), ..Default::default() })),
        options: Some(options),
        ..Default::default()
    }
}

/// An endpoint and whether it is in rotation.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct EndpointStatus {
    pub uri: String,
    pub healthy: bool,
}

/// Cheap to clone: clones share the endpoints and their connections.
#[derive(Clone)]
pub struct PlannerClient {
    pool: Arc<Pool>,
    config: Arc<ClientConfig>,
}

impl PlannerClient {
    /// One endpoint (e.g. `http://127.0.0.1:50051`, or `dns:///planner:50051`) with the
    /// default retry policy; every call gets `deadline`. Connections are made on first use.
    pub async fn connect(endpoint: &str, deadline: Duration) -> Result<Self, ClientError> {
        PlannerClient::with_config(ClientConfig::new([endpoint]).with_deadline(deadline)).await
    }

    /// Resolves the targets once (DNS names keep being re-resolved in the background).
    pub async fn with_config(config: ClientConfig) -> Result<Self, ClientError> {
        let pool = Pool::start(&config).await?;
        Ok(PlannerClient { pool, config: Arc::new(config) })
    }

    pub fn config(&self) -> &ClientConfig {
        &self.config
    }

    pub fn endpoints(&self) -> Vec<EndpointStatus> {
        self.pool.endpoints().into_iter().map(|(uri, healthy)| EndpointStatus { uri, healthy }).collect()
    }

    /// Health-checks every endpoint now; `healthy` is whether it answered SERVING.
    pub async fn probe_endpoints(&self) -> Vec<EndpointStatus> {
        self.pool.probe_all().await.into_iter().map(|(uri, healthy)| EndpointStatus { uri, healthy }).collect()
    }

    fn settings(&self, wire: WireDeadline) -> StreamSettings {
        StreamSettings { deadline: self.config.deadline, wire, window: self.config.stream_window, retry: self.config.retry.clone() }
    }

    /// Continuous operation: one answer per frame, in order. A replica that fails mid-stream
    /// is taken out of rotation and its unanswered frames are resent on another. Each frame
    /// must be answered within the deadline of its first send.
    pub fn plan_stream<S>(&self, frames: S) -> PlanStream
    where
        S: futures::Stream<Item = pb::PlanRequest> + Send + 'static,
    {
        stream::spawn(self.pool.clone(), self.settings(WireDeadline::Whole(self.config.stream_deadline)), frames)
    }

    /// One frame, with failover and retries; the whole answer.
    pub async fn plan(&self, request: pb::PlanRequest) -> Result<pb::FramePlan, ClientError> {
        use futures::StreamExt;
        let mut answers = stream::spawn(self.pool.clone(), self.settings(WireDeadline::FrontFrame), futures::stream::iter([request]));
        answers.next().await.unwrap_or_else(|| Err(ClientError::Status(tonic::Status::unavailable("stream ended without an answer"))))
    }

    /// Plans one cloud (camera frame, metres) and returns the whole answer.
    pub async fn plan_cloud(
        &mut self,
        frame_id: &str,
        sequence: u64,
        points: &[Point],
        options: pb::PlanOptions,
    ) -> Result<pb::FramePlan, ClientError> {
        self.plan(cloud_request(frame_id, sequence, points, options)).await
    }

    /// The `Plan` RPC: every event of one frame (maps, grasp sets, switching, summary).
    pub async fn plan_events(&self, request: pb::PlanRequest) -> Result<Vec<pb::PlanEvent>, ClientError> {
        self.unary("Plan", move |pool, replica, timeout| {
            let req = pool.request(request.clone(), Some(timeout));
            let mut planner = replica.planner.clone();
            async move {
                use futures::TryStreamExt;
                planner.plan(req).await?.into_inner().try_collect::<Vec<_>>().await
            }
        })
        .await
    }

    pub async fn model_info(&self) -> Result<pb::ModelInfo, ClientError> {
        self.unary("GetModelInfo", |pool, replica, timeout| {
            let req = pool.request(pb::GetModelInfoRequest {}, Some(timeout));
            let mut planner = replica.planner.clone();
            async move { planner.get_model_info(req).await.map(|r| r.into_inner()) }
        })
        .await
    }

    /// A call under one deadline (all attempts together), retried on another endpoint while
    /// the failure is the endpoint's.
    async fn unary<T, F, Fut>(&self, what: &str, call: F) -> Result<T, ClientError>
    where
        F: Fn(&Pool, &Replica, Duration) -> Fut,
        Fut: Future<Output = Result<T, tonic::Status>>,
    {
        let deadline = self.config.deadline;
        let deadline_at = Instant::now() + deadline;
        let policy = &self.config.retry;
        let mut avoid: Option<String> = None;
        let mut attempt = 0;
        loop {
            attempt += 1;
            let remaining = deadline_at.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                return Err(ClientError::deadline(what, deadline));
            }
            let replica = self.pool.pick(avoid.as_deref())?;
            let status = match tokio::time::timeout(remaining, call(&self.pool, &replica, remaining)).await {
                Err(_) => return Err(ClientError::deadline(what, deadline)),
                Ok(Ok(v)) => {
                    self.pool.mark_ok(&replica);
                    return Ok(v);
                }
                Ok(Err(s)) => error::normalise(s),
            };
            if !stream::replica_failed(&self.pool, &replica, &status).await {
                return Err(ClientError::Status(status));
            }
            self.pool.mark_failed(&replica);
            if attempt >= policy.max_attempts {
                return Err(ClientError::Status(tonic::Status::unavailable(format!(
                    "{what}: {attempt} attempts failed, last: {}",
                    status.message()
                ))));
            }
            avoid = Some(replica.uri.clone());
            let pause = backoff::delay(policy, attempt, &mut rand::rng());
            tokio::time::sleep(pause.min(deadline_at.saturating_duration_since(Instant::now()))).await;
        }
    }
}
