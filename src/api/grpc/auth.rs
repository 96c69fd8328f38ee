//! gRPC authentication and authorization: a tower layer on each gRPC server that checks
//! the client address's concurrency, the `authorization: Bearer` metadata (or the client
//! certificate), the method's scope and the key's limits, and puts the [`Principal`] in
//! the request's extensions for the handlers (the teleop stream checks
//! `teleop:ROBOT_ID` itself once it knows the robot).

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};

use tonic::{Code, Status};

use crate::auth::limits::{ClientLimiter, LimitError};
use crate::auth::{Auth, AuthError, PeerInfo, Principal, Scope, Transport};

/// What a method needs.
#[derive(Clone, Debug, PartialEq)]
pub enum Needs {
    Nothing,
    Key,
    Scope(Scope),
}

/// The requirement of a gRPC method path.
///
/// ```
/// use posebridge::api::grpc::auth::{needs, Needs};
/// use posebridge::auth::Scope;
/// assert_eq!(needs("/grpc.health.v1.Health/Check"), Needs::Nothing);
/// assert_eq!(needs("/posebridge.v1.Inference/AnalyzeFrame"), Needs::Scope(Scope::Infer));
/// assert_eq!(needs("/posebridge.v1.Teleop/Stream"), Needs::Key);
/// assert_eq!(needs("/posebridge.v1.Inference/StopAll"), Needs::Scope(Scope::Estop));
/// assert_eq!(needs("/posebridge.v1.Other/Call"), Needs::Scope(Scope::Admin));
/// ```
pub fn needs(path: &str) -> Needs {
    if path.starts_with("/grpc.health.v1.Health/") || path.starts_with("/grpc.reflection.") {
        Needs::Nothing
    } else if path == "/posebridge.v1.Inference/StopAll" {
        // Stopping every robot is the e-stop authority, not inference.
        Needs::Scope(Scope::Estop)
    } else if path == "/posebridge.v1.Inference/ListModels" {
        // Any key sees the names; file names and checksums only `admin` (the handler).
        Needs::Key
    } else if path.starts_with("/posebridge.v1.Inference/") {
        Needs::Scope(Scope::Infer)
    } else if path == "/posebridge.v1.Teleop/Stream" {
        // The stream checks `teleop:ROBOT_ID` once its configuration names the robot.
        Needs::Key
    } else {
        // Deny by default: a new service is `admin`'s alone until it is given a scope.
        Needs::Scope(Scope::Admin)
    }
}

/// The code of each refusal (the gRPC half of the one map; the REST half is
/// `api::http::auth::status`).
pub fn code(e: &AuthError) -> Code {
    match e {
        AuthError::Missing | AuthError::Malformed | AuthError::Invalid { .. } => {
            Code::Unauthenticated
        }
        AuthError::Forbidden { .. } => Code::PermissionDenied,
        AuthError::Limited(
            LimitError::Rate { .. }
            | LimitError::KeyConcurrency { .. }
            | LimitError::KeySessions { .. }
            | LimitError::ClientConcurrency { .. },
        ) => Code::ResourceExhausted,
    }
}

/// The status of a refusal, with `posebridge-kind` (and `retry-after` for limits).
pub fn status(e: &AuthError) -> Status {
    let mut status = Status::new(code(e), e.to_string());
    let metadata = status.metadata_mut();
    if let Ok(kind) = e.kind().parse() {
        metadata.insert("posebridge-kind", kind);
    }
    if let AuthError::Limited(l) = e {
        metadata.insert("retry-after", l.retry_after_s().into());
    }
    status
}

/// The layer (`Server::builder().layer(AuthLayer { .. })`).
#[derive(Clone, Debug)]
pub struct AuthLayer {
    pub auth: Arc<Auth>,
    pub per_client: Arc<ClientLimiter>,
    pub transport: Transport,
}

impl<S> tower::Layer<S> for AuthLayer {
    type Service = AuthService<S>;

    fn layer(&self, inner: S) -> Self::Service {
        AuthService {
            inner,
            layer: self.clone(),
        }
    }
}

/// See [`AuthLayer`].
#[derive(Clone, Debug)]
pub struct AuthService<S> {
    inner: S,
    layer: AuthLayer,
}

type Req = http::Request<tonic::body::Body>;
type Resp = http::Response<tonic::body::Body>;

impl<S> tower::Service<Req> for AuthService<S>
where
    S: tower::Service<Req, Response = Resp> + Clone + Send + 'static,
    S::Future: Send + 'static,
{
    type Response = Resp;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<Resp, S::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut request: Req) -> Self::Future {
        // The clone that was polled ready serves this call (tower's rule).
        let clone = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, clone);
        let layer = self.layer.clone();
        Box::pin(async move {
            let needs = needs(request.uri().path());
            if needs == Needs::Nothing {
                return inner.call(request).await;
            }
            let peer = request.extensions().get::<PeerInfo>().cloned();
            let _client_slot = match &peer {
                Some(p) => match layer.per_client.acquire(p.addr.ip()) {
                    Ok(slot) => Some(slot),
                    Err(e) => return Ok(status(&AuthError::Limited(e)).into_http()),
                },
                None => None,
            };
            let principal = layer.auth.authenticate(
                request
                    .headers()
                    .get(http::header::AUTHORIZATION)
                    .map(|v| v.as_bytes()),
                peer.as_ref().and_then(|p| p.cert_cn.as_deref()),
                peer.as_ref().map(|p| p.addr),
                layer.transport,
            );
            let principal = match principal {
                Ok(p) => p,
                Err(e) => return Ok(status(&e).into_http()),
            };
            if let Needs::Scope(scope) = &needs {
                if let Err(e) = principal.require(scope) {
                    return Ok(status(&e).into_http());
                }
            }
            let _key_slot = match principal.admit_request() {
                Ok(slot) => slot,
                Err(e) => return Ok(status(&e).into_http()),
            };
            request.extensions_mut().insert::<Principal>(principal);
            inner.call(request).await
        })
    }
}
