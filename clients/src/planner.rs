//! A typed client for `multigrasp.v1.GraspPlanner`: deadlines on every call, packed clouds.

use std::time::Duration;

use multigrasp_geometry::Point;
use multigrasp_proto::v1 as pb;
use multigrasp_proto::v1::grasp_planner_client::GraspPlannerClient;
use tonic::transport::{Channel, Endpoint};

/// Largest answer accepted, bytes (maps of a 1280×720 frame fit).
pub const MAX_RESPONSE_BYTES: usize = 64 << 20;

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("invalid endpoint {endpoint}: {source}")]
    Endpoint { endpoint: String, source: tonic::transport::Error },
    #[error("cannot connect to {endpoint}: {source}")]
    Connect { endpoint: String, source: tonic::transport::Error },
    #[error("planner answered {}: {}", .0.code(), .0.message())]
    Status(#[from] tonic::Status),
    #[error("frame {frame_id} failed: {message} (code {code}, field {field:?})")]
    Frame { frame_id: String, code: i32, message: String, field: String },
}

/// Packs points as the wire's little-endian f32 triples.
pub fn pack_xyz(points: &[Point]) -> Vec<u8> {
    points.iter().flatten().flat_map(|v| v.to_le_bytes()).collect()
}

pub struct PlannerClient {
    inner: GraspPlannerClient<Channel>,
    deadline: Duration,
}

impl PlannerClient {
    /// Connects to `endpoint` (e.g. `http://127.0.0.1:50051`); every call gets `deadline`.
    pub async fn connect(endpoint: &str, deadline: Duration) -> Result<Self, ClientError> {
        let ep = Endpoint::from_shared(endpoint.to_string())
            .map_err(|source| ClientError::Endpoint { endpoint: endpoint.into(), source })?
            .connect_timeout(Duration::from_secs(5));
        let channel = ep
            .connect()
            .await
            .map_err(|source| ClientError::Connect { endpoint: endpoint.into(), source })?;
        let inner = GraspPlannerClient::new(channel)
            .max_decoding_message_size(MAX_RESPONSE_BYTES)
            .max_encoding_message_size(MAX_RESPONSE_BYTES);
        Ok(PlannerClient { inner, deadline })
    }

    /// Plans one cloud (camera frame, metres) and returns the whole answer.
    pub async fn plan_cloud(
        &mut self,
        frame_id: &str,
        sequence: u64,
        points: &[Point],
        options: pb::PlanOptions,
    ) -> Result<pb::FramePlan, ClientError> {
        let req = pb::PlanRequest {
            frame_id: frame_id.into(),
            sequence,
            input: Some(pb::plan_request::Input::Cloud(pb::PointCloud { xyz_le_f32: pack_xyz(points) })),
            options: Some(options),
            ..Default::default()
        };
        let mut request = tonic::Request::new(tokio_stream_once(req));
        request.set_timeout(self.deadline);
        let mut answers = self.inner.plan_stream(request).await?.into_inner();
        let plan = answers
            .message()
            .await?
            .ok_or_else(|| tonic::Status::unavailable("stream ended without an answer"))?;
        if let Some(e) = &plan.error {
            return Err(ClientError::Frame {
                frame_id: plan.frame_id.clone(),
                code: e.code,
                message: e.message.clone(),
                field: e.field.clone(),
            });
        }
        Ok(plan)
    }

    pub async fn model_info(&mut self) -> Result<pb::ModelInfo, ClientError> {
        let mut request = tonic::Request::new(pb::GetModelInfoRequest {});
        request.set_timeout(self.deadline);
        Ok(self.inner.get_model_info(request).await?.into_inner())
    }
}

/// A one-frame request stream.
fn tokio_stream_once(req: pb::PlanRequest) -> impl tonic::codegen::tokio_stream::Stream<Item = pb::PlanRequest> {
    tonic::codegen::tokio_stream::iter([req])
}
