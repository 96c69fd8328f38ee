//! Transports. Only this module imports axum and tonic; both translate their types and
//! errors to and from the engine's.

pub mod grpc;
// The REST transport is the one that needs the OpenAPI derives (feature `openapi`).
#[cfg(feature = "openapi")]
pub mod http;
pub mod request_id;

/// The robot a request is for, sent by clients as a header (REST, WebSocket) or gRPC
/// metadata so the router (deploy/k8s/router) can hash on it without reading the body.
/// When present it must equal the robot id in the path or the stream's `SessionConfig`.
pub const ROBOT_ID_HEADER: &str = "x-posebridge-robot-id";
/// On every response: the ordinal of the replica that answered (`[cluster] ordinal`).
pub const REPLICA_HEADER: &str = "x-posebridge-replica";
/// On a wrong-replica refusal: the ordinal of the replica that owns the robot.
pub const OWNER_HEADER: &str = "x-posebridge-owner";
