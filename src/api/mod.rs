//! Transports. Only this module imports axum (and, later, tonic).

pub mod http;
