//! The gRPC transport: the unary `Inference` service on one port and the `Teleop` stream
//! on another, each with `grpc.health.v1` (NOT_SERVING until the models are warm) and
//! server reflection.

pub mod auth;
pub mod convert;
pub mod error;
pub mod inference;
pub mod stop_all;
pub mod teleop;
pub mod track;
pub mod wire;

use std::future::Future;
use std::sync::Arc;

use tokio_util::sync::CancellationToken;
use tonic_health::server::HealthReporter;
use tonic_health::ServingStatus;

use crate::engine::Engine;
use crate::metrics::Metrics;
use crate::teleop::sessions::Sessions;

/// The generated protobuf types and services.
pub mod pb {
    #![allow(clippy::all, missing_docs)]
    tonic::include_proto!("posebridge.v1");

    /// The encoded descriptor set, for reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        tonic::include_file_descriptor_set!("posebridge_descriptor");
}

/// Every call's span: its request id (the client's `x-request-id`, or a new one) and path,
/// so every log line of the call carries them.
fn request_span(request: &axum::http::Request<()>) -> tracing::Span {
    let id = crate::api::request_id::of(request.headers())
        .map(str::to_string)
        .unwrap_or_else(crate::api::request_id::new_id);
    tracing::info_span!("grpc", id = %id, path = %request.uri().path())
}

/// Counts a call by method and status code.
pub(crate) async fn observe<T>(
    metrics: &Metrics,
    method: &str,
    call: impl Future<Output = Result<T, tonic::Status>>,
) -> Result<T, tonic::Status> {
    let result = call.await;
    let code = match &result {
        Ok(_) => tonic::Code::Ok,
        Err(s) => s.code(),
    };
    metrics
        .grpc_requests
        .with_label_values(&[method, error::code_label(code)])
        .inc();
    result
}

/// Health for one gRPC port: the overall status ("") and the port's service.
#[derive(Clone)]
pub struct Health {
    reporter: HealthReporter,
    service: &'static str,
}

impl Health {
    /// Marks the port serving (models warm) or not.
    pub async fn set(&self, serving: bool) {
        let status = if serving {
            ServingStatus::Serving
        } else {
            ServingStatus::NotServing
        };
        self.reporter.set_service_status("", status).await;
        self.reporter.set_service_status(self.service, status).await;
    }
}

/// The services reflection lists on a port serving `service`: that service, health and
/// both reflection versions, never the other port's service.
fn reflected(service: &'static str) -> tonic_reflection::server::Builder<'static> {
    [
        service,
        "grpc.health.v1.Health",
        "grpc.reflection.v1.ServerReflection",
        "grpc.reflection.v1alpha.ServerReflection",
    ]
    .into_iter()
    .fold(
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_reflection::pb::v1::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_reflection::pb::v1alpha::FILE_DESCRIPTOR_SET)
            // Both versions are registered above, whichever one this builds.
            .include_reflection_service(false),
        |b, name| b.with_service_name(name),
    )
}

/// A gRPC port's health service and its reporter, NOT_SERVING to start with.
pub async fn health(
    service: &'static str,
) -> (
    Health,
    tonic_health::pb::health_server::HealthServer<impl tonic_health::pb::health_server::Health>,
) {
    let (reporter, server) = tonic_health::server::health_reporter();
    let health = Health { reporter, service };
    health.set(false).await;
    (health, server)
}

/// Accepted connections for a gRPC server (the listeners' TLS or plain connections,
/// with their peer as connect info).
pub trait Incoming: futures::Stream<Item = std::io::Result<Self::Io>> + Send + 'static {
    type Io: tokio::io::AsyncRead
        + tokio::io::AsyncWrite
        + tonic::transport::server::Connected
        + Unpin
        + Send
        + 'static;
}

impl<S, Io> Incoming for S
where
    S: futures::Stream<Item = std::io::Result<Io>> + Send + 'static,
    Io: tokio::io::AsyncRead
        + tokio::io::AsyncWrite
        + tonic::transport::server::Connected
        + Unpin
        + Send
        + 'static,
{
    type Io = Io;
}

/// Serves `posebridge.v1.Inference` (plus health and reflection) until `shutdown`;
/// `StopAll` latches the robots of `sessions` and of the other replicas (`stop_all`).
pub async fn serve_inference(
    incoming: impl Incoming,
    auth: auth::AuthLayer,
    engine: Arc<Engine>,
    sessions: Arc<Sessions>,
    health: tonic_health::pb::health_server::HealthServer<
        impl tonic_health::pb::health_server::Health,
    >,
    shutdown: CancellationToken,
) -> Result<(), tonic::transport::Error> {
    let server = engine.config().server.clone();
    let limit = server.max_body_bytes;
    let metrics = engine.metrics().clone();
    // A unary message is read before the handler, with the call's slots already taken:
    // it must arrive at the REST body rate.
    let rate = Some(crate::server::rest::BodyRate::of(&server));
    let service = pb::inference_server::InferenceServer::new(inference::InferenceService {
        engine,
        teleop: sessions,
    })
    .max_decoding_message_size(limit);
    builder(auth, health, "posebridge.v1.Inference", &server, rate)
        .add_service(wire::WireErrors::new(service, metrics))
        .serve_with_incoming_shutdown(incoming, shutdown.cancelled_owned())
        .await
}

/// Serves `posebridge.v1.Teleop` (plus health and reflection) until `shutdown`; open
/// streams get a final HOLD and end first.
pub async fn serve_teleop(
    incoming: impl Incoming,
    auth: auth::AuthLayer,
    engine: Arc<Engine>,
    sessions: Arc<Sessions>,
    health: tonic_health::pb::health_server::HealthServer<
        impl tonic_health::pb::health_server::Health,
    >,
    shutdown: CancellationToken,
) -> Result<(), tonic::transport::Error> {
    let server = engine.config().server.clone();
    let limit = server.max_body_bytes;
    let metrics = engine.metrics().clone();
    let service = pb::teleop_server::TeleopServer::new(teleop::TeleopService::new(
        sessions,
        shutdown.clone(),
    ))
    .max_decoding_message_size(limit);
    // The stream's request is open for the session's life: no body rate (the session's
    // own config and idle timeouts bound a silent one).
    builder(auth, health, "posebridge.v1.Teleop", &server, None)
        .add_service(wire::WireErrors::new(service, metrics))
        .serve_with_incoming_shutdown(incoming, shutdown.cancelled_owned())
        .await
}

/// A server with what every gRPC port has: HTTP/2 keepalive pings (a peer that stops
/// answering is dropped), request spans, call tracking for the idle timeout (and the
/// unary message rate), the credential check, health and reflection (v1 and v1alpha,
/// which grpcio's Python client still speaks) listing `service`'s port only.
fn builder(
    auth: auth::AuthLayer,
    health: tonic_health::pb::health_server::HealthServer<
        impl tonic_health::pb::health_server::Health,
    >,
    service: &'static str,
    server: &crate::config::ServerConfig,
    unary_rate: Option<crate::server::rest::BodyRate>,
) -> tonic::transport::server::Router<
    tower::layer::util::Stack<
        auth::AuthLayer,
        tower::layer::util::Stack<track::TrackLayer, tower::layer::util::Identity>,
    >,
> {
    let ms = std::time::Duration::from_millis;
    // The descriptor sets are compiled in; should one not parse, the port serves
    // without reflection rather than not at all.
    let v1 = reflected(service)
        .build_v1()
        .inspect_err(|e| tracing::error!(error = %e, "reflection v1 unavailable"))
        .ok();
    let v1alpha = reflected(service)
        .build_v1alpha()
        .inspect_err(|e| tracing::error!(error = %e, "reflection v1alpha unavailable"))
        .ok();
    tonic::transport::Server::builder()
        .http2_keepalive_interval(Some(ms(server.http2_keepalive_interval_ms)))
        .http2_keepalive_timeout(Some(ms(server.http2_keepalive_timeout_ms)))
        .trace_fn(request_span)
        .layer(track::TrackLayer { unary_rate })
        .layer(auth)
        .add_service(health)
        .add_optional_service(v1)
        .add_optional_service(v1alpha)
}
