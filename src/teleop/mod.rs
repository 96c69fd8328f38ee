//! Teleop sessions: the per-stream state (tracking, filtering, calibration, governor)
//! behind the gRPC `Teleop` stream, independent of any transport.
pub mod filter;
pub mod session;
