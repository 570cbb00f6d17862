//! The tower layer in front of every gRPC service: decides from the request path what a
//! call needs (nothing, or a token with a role) and answers UNAUTHENTICATED or
//! PERMISSION_DENIED itself before the request reaches a handler. A layer rather than a
//! tonic interceptor because an interceptor does not see the method path.

use std::sync::Arc;
use std::task::{Context, Poll};

use futures::future::{Either, Ready, ready};
use tower::{Layer, Service};

use multigrasp_api::v1::grasp_planner_server::SERVICE_NAME as PLANNER_SERVICE;

use super::{AuthError, Role, TokenTable};
use crate::api::{auth_status, code_name};
use crate::metrics;

/// What a request path requires.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Access {
    /// Health and reflection: probes and service discovery carry no secret.
    Open,
    /// A valid token with this role.
    Role(Role),
    /// A valid token, any role: paths no handler serves (they then get UNIMPLEMENTED
    /// without telling an anonymous caller what exists).
    Authenticated,
}

const OPEN_SERVICES: [&str; 3] =
    ["grpc.health.v1.Health", "grpc.reflection.v1.ServerReflection", "grpc.reflection.v1alpha.ServerReflection"];

/// The access rule of a gRPC path `/package.Service/Method`.
pub fn access_of(path: &str) -> Access {
    let (service, method) = split_path(path);
    if OPEN_SERVICES.contains(&service) {
        return Access::Open;
    }
    if service == PLANNER_SERVICE {
        match method {
            "Plan" | "PlanStream" => return Access::Role(Role::Plan),
            "GetModelInfo" => return Access::Role(Role::Info),
            _ => {}
        }
    }
    Access::Authenticated
}

fn split_path(path: &str) -> (&str, &str) {
    let trimmed = path.strip_prefix('/').unwrap_or(path);
    trimmed.split_once('/').unwrap_or((trimmed, ""))
}

/// Metric label of a path: the planner's methods by name, anything else `other`.
pub(crate) fn method_label(path: &str) -> &'static str {
    match split_path(path) {
        (s, "Plan") if s == PLANNER_SERVICE => "Plan",
        (s, "PlanStream") if s == PLANNER_SERVICE => "PlanStream",
        (s, "GetModelInfo") if s == PLANNER_SERVICE => "GetModelInfo",
        _ => "other",
    }
}

/// Checks one request's `authorization` header against `table`.
pub fn check<B>(table: &TokenTable, req: &http::Request<B>) -> Result<(), AuthError> {
    let path = req.uri().path();
    let needed = access_of(path);
    if needed == Access::Open {
        return Ok(());
    }
    let header = req.headers().get(http::header::AUTHORIZATION).map(|v| v.as_bytes());
    let entry = table.authenticate(header)?;
    match needed {
        Access::Role(role) if !entry.has(role) => {
            Err(AuthError::MissingRole { token_name: entry.name.clone(), role, method: path.to_string() })
        }
        _ => Ok(()),
    }
}

/// Authentication for a whole tonic server; `None` lets every request through (auth off).
#[derive(Clone, Debug)]
pub struct AuthLayer {
    table: Option<Arc<TokenTable>>,
}

impl AuthLayer {
    pub fn new(table: Option<TokenTable>) -> Self {
        AuthLayer { table: table.map(Arc::new) }
    }
}

impl<S> Layer<S> for AuthLayer {
    type Service = AuthService<S>;

    fn layer(&self, inner: S) -> Self::Service {
        AuthService { inner, table: self.table.clone() }
    }
}

#[derive(Clone, Debug)]
pub struct AuthService<S> {
    inner: S,
    table: Option<Arc<TokenTable>>,
}

impl<S, ReqBody, ResBody> Service<http::Request<ReqBody>> for AuthService<S>
where
    S: Service<http::Request<ReqBody>, Response = http::Response<ResBody>>,
    ResBody: Default,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = Either<Ready<Result<S::Response, S::Error>>, S::Future>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<ReqBody>) -> Self::Future {
        let Some(table) = &self.table else {
            return Either::Right(self.inner.call(req));
        };
        match check(table, &req) {
            Ok(()) => Either::Right(self.inner.call(req)),
            Err(e) => {
                let status = auth_status(&e);
                let method = method_label(req.uri().path());
                // The error's text names the token (never its secret) and the method.
                tracing::warn!(method, code = code_name(status.code()), reason = %e, "request refused");
                metrics::request(method, code_name(status.code()));
                Either::Left(ready(Ok(status.into_http())))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_map_to_roles() {
        assert_eq!(access_of("/grpc.health.v1.Health/Check"), Access::Open);
        assert_eq!(access_of("/grpc.health.v1.Health/Watch"), Access::Open);
        assert_eq!(access_of("/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo"), Access::Open);
        assert_eq!(access_of("/multigrasp.v1.GraspPlanner/Plan"), Access::Role(Role::Plan));
        assert_eq!(access_of("/multigrasp.v1.GraspPlanner/PlanStream"), Access::Role(Role::Plan));
        assert_eq!(access_of("/multigrasp.v1.GraspPlanner/GetModelInfo"), Access::Role(Role::Info));
        assert_eq!(access_of("/multigrasp.v1.GraspPlanner/Nope"), Access::Authenticated);
        assert_eq!(access_of("/grpc.health.v1.Healthz/Check"), Access::Authenticated);
        assert_eq!(access_of(""), Access::Authenticated);
        assert_eq!(method_label("/multigrasp.v1.GraspPlanner/PlanStream"), "PlanStream");
        assert_eq!(method_label("/other.Svc/Plan"), "other");
    }

    #[test]
    fn check_reads_the_authorization_header() {
        let mut table = TokenTable::default();
        table.add_text("t", "info-only info info-token-0123456789", 16).unwrap();
        let req = |path: &str, auth: Option<&str>| {
            let mut b = http::Request::builder().uri(path);
            if let Some(a) = auth {
                b = b.header("authorization", a);
            }
            b.body(()).unwrap()
        };
        assert_eq!(check(&table, &req("/grpc.health.v1.Health/Check", None)), Ok(()));
        assert_eq!(check(&table, &req("/multigrasp.v1.GraspPlanner/Plan", None)), Err(AuthError::Missing));
        let info = Some("Bearer info-token-0123456789");
        assert_eq!(check(&table, &req("/multigrasp.v1.GraspPlanner/GetModelInfo", info)), Ok(()));
        assert!(matches!(
            check(&table, &req("/multigrasp.v1.GraspPlanner/Plan", info)),
            Err(AuthError::MissingRole { role: Role::Plan, .. })
        ));
    }
}
