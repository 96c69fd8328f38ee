//! Transports. Only this module imports axum and tonic; both translate their types and
//! errors to and from the engine's.

pub mod grpc;
pub mod http;
pub mod request_id;
