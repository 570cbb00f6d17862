//! The server's own `grpc-timeout` enforcement for the whole call until its response headers.
//!
//! tonic's transport has a timeout layer too, but it sits outside every user layer and its
//! expiry becomes CANCELLED "Timeout expired" after the last user layer has run, so no layer
//! can rewrite it. gRPC's status table says an expired deadline is DEADLINE_EXCEEDED, so
//! this layer answers first: its timer is set [`DEADLINE_LEAD`] before tonic's, and tonic's
//! layer polls the inner call before its own timer, so when both have fired this answer wins.

use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Duration;

use tower::{Layer, Service};

use super::parse_grpc_timeout;
use crate::api::code_name;
use crate::auth::method_label;
use crate::metrics;

/// How much earlier than the deadline the server answers: one tick of tokio's timer wheel.
pub const DEADLINE_LEAD: Duration = Duration::from_millis(1);

#[derive(Clone, Copy, Debug, Default)]
pub struct DeadlineLayer;

impl<S> Layer<S> for DeadlineLayer {
    type Service = DeadlineService<S>;

    fn layer(&self, inner: S) -> Self::Service {
        DeadlineService { inner }
    }
}

#[derive(Clone, Debug)]
pub struct DeadlineService<S> {
    inner: S,
}

impl<S, ReqBody, ResBody> Service<http::Request<ReqBody>> for DeadlineService<S>
where
    S: Service<http::Request<ReqBody>, Response = http::Response<ResBody>>,
    S::Future: Send + 'static,
    ResBody: Default,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<S::Response, S::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<ReqBody>) -> Self::Future {
        let timeout = req.headers().get("grpc-timeout").and_then(|v| v.to_str().ok()).and_then(parse_grpc_timeout);
        let method = method_label(req.uri().path());
        let call = self.inner.call(req);
        let Some(timeout) = timeout else {
            return Box::pin(call);
        };
        Box::pin(async move {
            match tokio::time::timeout(timeout.saturating_sub(DEADLINE_LEAD), call).await {
                Ok(answer) => answer,
                Err(_) => {
                    let status = tonic::Status::deadline_exceeded(format!(
                        "the deadline (grpc-timeout {} ms) passed before the answer began",
                        timeout.as_secs_f64() * 1e3
                    ));
                    metrics::request(method, code_name(status.code()));
                    Ok(status.into_http())
                }
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tower::ServiceExt;

    /// An inner service that answers OK after `delay`.
    fn slow(
        delay: Duration,
    ) -> impl Service<http::Request<()>, Response = http::Response<String>, Error = std::convert::Infallible, Future: Send> + Clone {
        tower::service_fn(move |_req: http::Request<()>| async move {
            tokio::time::sleep(delay).await;
            Ok::<_, std::convert::Infallible>(http::Response::new("answer".to_string()))
        })
    }

    fn request(timeout: Option<&str>) -> http::Request<()> {
        let mut b = http::Request::builder().uri("/multigrasp.v1.GraspPlanner/GetModelInfo");
        if let Some(t) = timeout {
            b = b.header("grpc-timeout", t);
        }
        b.body(()).unwrap()
    }

    #[tokio::test]
    async fn an_expired_deadline_is_deadline_exceeded_at_it() {
        let inner_delay = Duration::from_secs(3);
        let svc = DeadlineLayer.layer(slow(inner_delay));
        let started = std::time::Instant::now();
        let resp = svc.oneshot(request(Some("100m"))).await.unwrap();
        let waited = started.elapsed();
        assert_eq!(resp.headers()["grpc-status"], "4");
        assert!(waited >= Duration::from_millis(100) - DEADLINE_LEAD, "{waited:?}");
        assert!(waited < inner_delay, "{waited:?}: the answer waited for the inner call");
        assert!(resp.body().is_empty());
    }

    #[tokio::test]
    async fn calls_within_their_deadline_or_without_one_pass_through() {
        for timeout in [Some("5S"), None, Some("garbage")] {
            let svc = DeadlineLayer.layer(slow(Duration::from_millis(20)));
            let resp = svc.oneshot(request(timeout)).await.unwrap();
            assert!(resp.headers().get("grpc-status").is_none(), "{timeout:?}");
            assert_eq!(resp.body(), "answer");
        }
    }
}
