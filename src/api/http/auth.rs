//! REST authentication and authorization: a middleware that, per matched route, checks
//! the client address's concurrency, the `Authorization: Bearer` token and the route's
//! scope and the key's limits, and puts the [`Principal`] in the request's extensions.
//! Refusals happen before the body is read; the server's connection loop then closes the
//! connection and says `Connection: close` (`server::rest`).

use std::sync::Arc;

use axum::extract::{FromRequestParts, MatchedPath, Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::Json;

use super::console;
use super::error::ErrorBody;
use crate::auth::limits::{ClientLimiter, LimitError};
use crate::auth::{Auth, AuthError, PeerInfo, Principal, Scope, Transport};

/// What the middleware needs.
#[derive(Clone, Debug)]
pub struct HttpAuth {
    pub auth: Arc<Auth>,
    pub per_client: Arc<ClientLimiter>,
}

/// What a route needs.
#[derive(Clone, Debug, PartialEq)]
pub enum Needs {
    /// Nothing: probes.
    Nothing,
    /// Any valid key (the handler checks more).
    Key,
    Scope(Scope),
    /// A scope, with the key in the header or, for browsers (which cannot set headers on
    /// a WebSocket), in the first message: without a header the handler authenticates.
    ScopeOrHello(Scope),
}

/// The requirement of a matched route (`None`: no route matched) and its path parameters.
///
/// ```
/// use posebridge::api::http::auth::{needs, Needs};
/// use posebridge::auth::Scope;
/// assert_eq!(needs(Some("/healthz"), &[]), Needs::Nothing);
/// assert_eq!(needs(Some("/console/{*path}"), &[]), Needs::Nothing);
/// assert_eq!(needs(Some("/v1/urdf/{robot}"), &[]), Needs::Scope(Scope::Infer));
/// assert_eq!(needs(Some("/v1/frames"), &[]), Needs::Scope(Scope::Infer));
/// assert_eq!(needs(Some("/metrics"), &[]), Needs::Scope(Scope::Admin));
/// assert_eq!(needs(Some("/v1/models"), &[]), Needs::Key);
/// assert_eq!(needs(None, &[]), Needs::Key);
/// assert_eq!(needs(Some("/v1/new-route"), &[]), Needs::Scope(Scope::Admin));
/// let arm = Scope::Teleop(Some("arm-1".into()));
/// let params = [("robot_id", "arm-1")];
/// assert_eq!(needs(Some("/v1/robots/{robot_id}/frames"), &params), Needs::Scope(arm.clone()));
/// assert_eq!(needs(Some("/v1/robots/{robot_id}/operate"), &params), Needs::ScopeOrHello(arm));
/// // Without its parameter (the OpenAPI document): any robot's scope.
/// assert_eq!(needs(Some("/v1/robots/{robot_id}/keypoints"), &[]), Needs::Scope(Scope::Teleop(None)));
/// ```
pub fn needs(route: Option<&str>, params: &[(&str, &str)]) -> Needs {
    // Operating a robot is what its controller's Teleop stream needs: `teleop:ROBOT_ID`.
    let robot = || {
        Scope::Teleop(
            params
                .iter()
                .find(|(k, _)| *k == "robot_id")
                .map(|(_, v)| v.to_string()),
        )
    };
    match route {
        Some("/v1/robots/{robot_id}/frames" | "/v1/robots/{robot_id}/keypoints") => {
            Needs::Scope(robot())
        }
        Some("/v1/robots/{robot_id}/operate") => Needs::ScopeOrHello(robot()),
        Some("/healthz" | "/readyz") => Needs::Nothing,
        // The operator console's page and scripts: public, so that a browser can load
        // it and then ask for the key; every API call it makes carries the key.
        Some(console::INDEX | console::INDEX_SLASH | console::ASSETS) => Needs::Nothing,
        Some(
            "/v1/frames"
            | "/v1/keypoints"
            | "/v1/robots"
            | "/v1/urdf/{robot}"
            | "/v1/robots/{robot_id}/replica",
        ) => Needs::Scope(Scope::Infer),
        // Any key sees the model names; paths and checksums only `admin` (the handler).
        Some("/v1/models") => Needs::Key,
        // utoipa-swagger-ui's routes.
        Some("/docs" | "/docs/" | "/docs/{*rest}" | "/docs{*rest}" | "/openapi.json") => {
            Needs::Scope(Scope::Infer)
        }
        Some("/metrics") => Needs::Scope(Scope::Admin),
        // Deny by default: a route added without a line here is `admin`'s alone until it
        // is given its scope, never open to every key.
        Some(_) => Needs::Scope(Scope::Admin),
        // No route (404): any key learns that much, no one without one.
        None => Needs::Key,
    }
}

/// The middleware (`middleware::from_fn_with_state(http_auth, auth::authorize)`).
pub async fn authorize(State(state): State<HttpAuth>, request: Request, next: Next) -> Response {
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_string());
    let (mut parts, body) = request.into_parts();
    let params = match axum::extract::RawPathParams::from_request_parts(&mut parts, &()).await {
        Ok(p) => p
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect(),
        Err(_) => Vec::new(),
    };
    let mut request = Request::from_parts(parts, body);
    let params: Vec<(&str, &str)> = params
        .iter()
        .map(|(k, v)| (k.as_str(), v.as_str()))
        .collect();
    let needs = needs(route.as_deref(), &params);
    if needs == Needs::Nothing {
        return next.run(request).await;
    }
    let has_credential = request.headers().contains_key(header::AUTHORIZATION)
        || request
            .extensions()
            .get::<PeerInfo>()
            .is_some_and(|p| p.cert_cn.is_some());
    if matches!(needs, Needs::ScopeOrHello(_))
        && !has_credential
        && state.auth.mode() != crate::auth::Mode::Open
    {
        // The handler authenticates the hello's key (and counts the refusals).
        request
            .extensions_mut()
            .insert(crate::api::http::operator::ws::HelloAuth(
                state.auth.clone(),
            ));
        return next.run(request).await;
    }
    let peer = request.extensions().get::<PeerInfo>().cloned();
    let _client_slot = match &peer {
        Some(p) => match state.per_client.acquire(p.addr.ip()) {
            Ok(slot) => Some(slot),
            Err(e) => return refuse(AuthError::Limited(e)),
        },
        None => None,
    };
    let principal = match state.auth.authenticate(
        request
            .headers()
            .get(header::AUTHORIZATION)
            .map(HeaderValue::as_bytes),
        peer.as_ref().and_then(|p| p.cert_cn.as_deref()),
        peer.as_ref().map(|p| p.addr),
        Transport::Http,
    ) {
        Ok(p) => p,
        Err(e) => return refuse(e),
    };
    if let Needs::Scope(scope) | Needs::ScopeOrHello(scope) = &needs {
        if let Err(e) = principal.require(scope) {
            return refuse(e);
        }
    }
    let _key_slot = match principal.admit_request() {
        Ok(slot) => slot,
        Err(e) => return refuse(e),
    };
    request.extensions_mut().insert::<Principal>(principal);
    next.run(request).await
}

/// The status and `kind` of each refusal (the REST half of the one map; the gRPC half
/// is `api::grpc::auth::status`).
pub fn status(e: &AuthError) -> StatusCode {
    match e {
        AuthError::Missing | AuthError::Malformed | AuthError::Invalid { .. } => {
            StatusCode::UNAUTHORIZED
        }
        AuthError::Forbidden { .. } => StatusCode::FORBIDDEN,
        AuthError::Limited(
            LimitError::Rate { .. }
            | LimitError::KeyConcurrency { .. }
            | LimitError::KeySessions { .. }
            | LimitError::ClientConcurrency { .. },
        ) => StatusCode::TOO_MANY_REQUESTS,
    }
}

/// The error response of a refusal: JSON body, `WWW-Authenticate` on 401, `Retry-After`
/// on 429.
pub fn response(e: &AuthError) -> Response {
    let status = status(e);
    let field = match e {
        AuthError::Missing | AuthError::Malformed | AuthError::Invalid { .. } => {
            Some("authorization".to_string())
        }
        AuthError::Forbidden { .. } | AuthError::Limited(_) => None,
    };
    let body = ErrorBody {
        error: e.to_string(),
        kind: e.kind(),
        field,
    };
    let mut response = (status, Json(body)).into_response();
    let headers = response.headers_mut();
    if status == StatusCode::UNAUTHORIZED {
        headers.insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
    }
    if let AuthError::Limited(l) = e {
        headers.insert(header::RETRY_AFTER, HeaderValue::from(l.retry_after_s()));
    }
    response
}

fn refuse(e: AuthError) -> Response {
    response(&e)
}

/// Documents the bearer scheme, and 401/403/429 on every route that needs a key, in the
/// OpenAPI document (`#[openapi(modifiers(&SecurityDoc))]`).
pub struct SecurityDoc;

impl utoipa::Modify for SecurityDoc {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{
            HttpAuthScheme, HttpBuilder, SecurityRequirement, SecurityScheme,
        };
        use utoipa::openapi::{ContentBuilder, Ref, ResponseBuilder};
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .bearer_format("pb.<key id>.<secret> (posebridge keys create)")
                    .build(),
            ),
        );
        let refusal = |description: &str| {
            ResponseBuilder::new()
                .description(description)
                .content(
                    "application/json",
                    ContentBuilder::new()
                        .schema(Some(Ref::from_schema_name("ErrorBody")))
                        .build(),
                )
                .build()
        };
        for (path, item) in openapi.paths.paths.iter_mut() {
            if needs(Some(path), &[]) == Needs::Nothing {
                continue;
            }
            let operations = [
                &mut item.get,
                &mut item.put,
                &mut item.post,
                &mut item.delete,
                &mut item.patch,
            ];
            for op in operations.into_iter().flatten() {
                op.security = Some(vec![SecurityRequirement::new(
                    "bearer",
                    Vec::<String>::new(),
                )]);
                let r = &mut op.responses.responses;
                r.entry("401".into()).or_insert_with(|| {
                    refusal("Missing, malformed or unknown credential (kind unauthenticated).")
                        .into()
                });
                r.entry("403".into()).or_insert_with(|| {
                    refusal("The key lacks the route's scope, named in `error` (kind forbidden).")
                        .into()
                });
                r.entry("429".into()).or_insert_with(|| {
                    refusal("Overloaded, or a per-key or per-client limit; see Retry-After.").into()
                });
            }
        }
    }
}
