//! The REST API: a thin translation from HTTP to [`Engine`] calls.

pub mod auth;
pub mod console;
pub mod error;
pub mod frames;
pub mod keypoints;
pub mod operator;
pub mod replica;
pub mod robots;

use std::sync::Arc;
use std::time::Instant;

use axum::extract::{MatchedPath, Request, State};
use axum::http::{header, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Serialize;
use utoipa::OpenApi;

use crate::engine::{Engine, EngineError, ModelInfo};
use crate::metrics::Metrics;
use auth::SecurityDoc;
use error::{ApiError, ErrorBody};

/// What every handler shares.
#[derive(Clone)]
pub struct AppState {
    pub engine: Arc<Engine>,
    pub metrics: Arc<Metrics>,
    /// Operator stations: the teleop sessions they attach to, and their REST leases.
    pub operators: Arc<operator::Operators>,
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "posebridge",
        description = "Camera frames or 3D keypoints in; body keypoints, filled joints and governed robot commands out."
    ),
    paths(
        frames::post_frames,
        keypoints::post_keypoints,
        robots::list_robots,
        robots::robot_urdf,
        operator::rest::post_robot_frames,
        operator::rest::post_robot_keypoints,
        replica::get_replica,
        healthz,
        readyz,
        list_models
    ),
    components(schemas(ErrorBody, Status, ModelsResponse)),
    modifiers(&SecurityDoc)
)]
pub struct ApiDoc;

/// The router with every route and the metrics middleware, without authentication
/// (tests of the handlers).
pub fn app(state: AppState) -> Router {
    routes(state.clone(), None)
}

/// The router behind authentication (what the server serves).
pub fn secured_app(state: AppState, auth: auth::HttpAuth) -> Router {
    routes(state, Some(auth))
}

/// The operations port (`server.metrics_addr`): `/metrics`, `/healthz` and `/readyz`,
/// without keys or TLS, for scrapers and probes (kubelet gRPC probes speak no TLS). Bind
/// it where only they can reach it.
pub fn metrics_app(state: AppState) -> Router {
    Router::new()
        .route("/metrics", get(metrics))
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .with_state(state)
}

fn routes(state: AppState, auth: Option<auth::HttpAuth>) -> Router {
    let router = Router::new()
        .route("/v1/frames", post(frames::post_frames))
        .route("/v1/keypoints", post(keypoints::post_keypoints))
        .route("/v1/models", get(list_models))
        .route("/v1/robots", get(robots::list_robots))
        .route("/v1/urdf/{robot}", get(robots::robot_urdf))
        .merge(console::routes())
        .route(
            "/v1/robots/{robot_id}/frames",
            post(operator::rest::post_robot_frames),
        )
        .route(
            "/v1/robots/{robot_id}/keypoints",
            post(operator::rest::post_robot_keypoints),
        )
        // Not in the OpenAPI document (a WebSocket); docs/operator.md describes it.
        .route("/v1/robots/{robot_id}/operate", get(operator::ws::operate))
        .route("/v1/robots/{robot_id}/replica", get(replica::get_replica))
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        // Serves the document at /openapi.json and the UI at /docs.
        .merge(utoipa_swagger_ui::SwaggerUi::new("/docs").url("/openapi.json", ApiDoc::openapi()))
        .fallback(error::not_found)
        .method_not_allowed_fallback(error::method_not_allowed);
    // Robot-keyed paths: after authentication (a client without a key learns nothing),
    // before the handlers.
    let router = router.layer(middleware::from_fn_with_state(
        state.clone(),
        replica::check,
    ));
    // Inside `track`, so refusals are counted and carry a request id like any answer.
    let router = match auth {
        Some(a) => router.layer(middleware::from_fn_with_state(a, auth::authorize)),
        None => router,
    };
    router
        .layer(middleware::from_fn_with_state(state.clone(), replica::stamp))
        .layer(middleware::from_fn_with_state(state.clone(), track))
        // The frames handler enforces its own, configurable limit with a JSON 413.
        .layer(axum::extract::DefaultBodyLimit::disable())
        .with_state(state)
}

/// Counts and times every request by matched route (bounded labels) and status, inside a
/// span carrying the request id.
async fn track(State(state): State<AppState>, mut request: Request, next: Next) -> Response {
    use crate::api::request_id;
    use tracing::Instrument;
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_string());
    let id = request_id::of(request.headers())
        .map(str::to_string)
        .unwrap_or_else(request_id::new_id);
    // `request_id` keeps or makes visible ASCII only, so the fallback is never taken.
    let header = axum::http::HeaderValue::from_str(&id)
        .unwrap_or_else(|_| axum::http::HeaderValue::from_static("-"));
    request
        .headers_mut()
        .insert(request_id::HEADER, header.clone());
    let span = tracing::info_span!("request", id = %id, method = %request.method(), path = %request.uri().path());
    let started = Instant::now();
    let mut response = next.run(request).instrument(span.clone()).await;
    response.headers_mut().insert(request_id::HEADER, header);
    let route = route.unwrap_or_else(|| "unmatched".to_string());
    let status = response.status().as_u16().to_string();
    let ms = started.elapsed().as_secs_f64() * 1e3;
    span.in_scope(|| {
        if response.status().is_server_error() {
            tracing::warn!(%status, ms, "request failed");
        } else {
            tracing::debug!(%status, ms, "request");
        }
    });
    state
        .metrics
        .http_requests
        .with_label_values(&[&route, &status])
        .inc();
    state
        .metrics
        .http_duration
        .with_label_values(&[&route, &status])
        .observe(started.elapsed().as_secs_f64());
    response
}

/// A liveness or readiness answer.
#[derive(Serialize, utoipa::ToSchema)]
pub struct Status {
    pub status: &'static str,
}

/// Live: the process serves HTTP.
#[utoipa::path(get, path = "/healthz", responses((status = 200, body = Status)), tag = "health")]
pub async fn healthz() -> Json<Status> {
    Json(Status { status: "ok" })
}

/// Ready: the models are loaded and warmed.
#[utoipa::path(get, path = "/readyz", responses((status = 200, body = Status), (status = 503, body = ErrorBody)), tag = "health")]
pub async fn readyz(State(state): State<AppState>) -> Result<Json<Status>, ApiError> {
    if state.engine.is_ready() {
        Ok(Json(Status { status: "ready" }))
    } else {
        Err(EngineError::NotReady.into())
    }
}

/// The models served.
#[derive(Serialize, utoipa::ToSchema)]
pub struct ModelsResponse {
    pub models: Vec<ModelInfo>,
}

/// The models served, with their provenance and checksums.
#[utoipa::path(get, path = "/v1/models", responses((status = 200, body = ModelsResponse)), tag = "models")]
///
/// File paths, checksums and sources are shown to `admin` keys only (empty otherwise):
/// they tell an attacker which files to go for.
pub async fn list_models(
    State(state): State<AppState>,
    principal: Option<axum::Extension<crate::auth::Principal>>,
) -> Json<ModelsResponse> {
    let details = principal.is_none_or(|p| p.allows(&crate::auth::Scope::Admin));
    let models = state.engine.models().iter();
    Json(ModelsResponse {
        models: if details {
            models.cloned().collect()
        } else {
            models.map(without_details).collect()
        },
    })
}

/// A model's name, workers and tensors, without where it lives or its checksum.
pub fn without_details(m: &ModelInfo) -> ModelInfo {
    let mut m = m.clone();
    m.path = std::path::PathBuf::new();
    m.entry.file = String::new();
    m.entry.sha256 = String::new();
    m.entry.source = serde_json::Value::Null;
    m
}

async fn metrics(State(state): State<AppState>) -> impl IntoResponse {
    (
        StatusCode::OK,
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        state.metrics.render(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The committed OpenAPI document is the one served. `UPDATE_OPENAPI=1 cargo test --lib
    /// openapi` rewrites it after a deliberate API change.
    #[test]
    fn the_openapi_document_matches_its_snapshot() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/docs/openapi.json");
        let served = ApiDoc::openapi().to_pretty_json().unwrap() + "\n";
        if std::env::var_os("UPDATE_OPENAPI").is_some() {
            std::fs::write(path, &served).unwrap();
        }
        let committed = std::fs::read_to_string(path).unwrap_or_default();
        assert!(
            committed == served,
            "docs/openapi.json differs from the served document; run \
             `UPDATE_OPENAPI=1 cargo test --lib openapi` and review the diff"
        );
    }

    /// The pre-registered route labels are the router's routes: the documented ones and
    /// `/metrics`.
    #[test]
    fn route_labels_are_the_routes() {
        let doc = ApiDoc::openapi();
        let mut routes: Vec<&str> = doc.paths.paths.keys().map(String::as_str).collect();
        routes.push("/metrics");
        // A WebSocket: documented in docs/operator.md, not in OpenAPI.
        routes.push("/v1/robots/{robot_id}/operate");
        routes.sort_unstable();
        let mut labels = crate::metrics::ROUTES.to_vec();
        labels.sort_unstable();
        assert_eq!(routes, labels);
    }

    #[test]
    fn the_keypoints_bounds_in_the_document_are_the_validated_ones() {
        let doc = serde_json::to_value(ApiDoc::openapi()).unwrap();
        let k = &doc["components"]["schemas"]["KeypointsRequest"]["properties"]["keypoints"];
        assert_eq!(k["minItems"], 1);
        assert_eq!(k["maxItems"], crate::pose::topology::BODY_LANDMARKS);
    }
}
