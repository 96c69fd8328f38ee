//! The gRPC transport: the unary `Inference` service on one port and the `Teleop` stream
//! on another, each with `grpc.health.v1` (NOT_SERVING until the models are warm) and
//! server reflection.

pub mod auth;
pub mod convert;
pub mod error;
pub mod inference;
pub mod teleop;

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

fn reflection() -> tonic_reflection::server::v1::ServerReflectionServer<
    impl tonic_reflection::server::v1::ServerReflection,
> {
    tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()
        .expect("the embedded descriptor sets are valid")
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
/// `StopAll` latches the robots of `sessions`.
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
    let limit = engine.config().server.max_body_bytes;
    let service = pb::inference_server::InferenceServer::new(inference::InferenceService {
        engine,
        teleop: sessions,
    })
    .max_decoding_message_size(limit);
    builder()
        .layer(auth)
        .add_service(health)
        .add_service(reflection())
        .add_service(service)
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
    let limit = engine.config().server.max_body_bytes;
    let service = pb::teleop_server::TeleopServer::new(teleop::TeleopService::new(
        sessions,
        shutdown.clone(),
    ))
    .max_decoding_message_size(limit);
    builder()
        .layer(auth)
        .add_service(health)
        .add_service(reflection())
        .add_service(service)
        .serve_with_incoming_shutdown(incoming, shutdown.cancelled_owned())
        .await
}

/// A server with what every gRPC port has: request spans.
fn builder() -> tonic::transport::Server {
    tonic::transport::Server::builder().trace_fn(request_span)
}
