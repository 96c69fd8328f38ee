//! Transports. Only this module imports axum and tonic; both translate their types and
//! errors to and from the engine's.

pub mod grpc;
// The REST transport is the one that needs the OpenAPI derives (feature `openapi`).
#[cfg(feature = "openapi")]
pub mod http;
pub mod request_id;
