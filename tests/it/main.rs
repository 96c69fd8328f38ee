//! The integration tests, one crate so that the suite links once: real servers on
//! loopback port-0 sockets, the real models, real clients.

// Test code: a failed unwrap is a failed test (helpers outside #[test] fns included).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod auth;
mod batching;
mod binary;
#[allow(dead_code)]
mod common;
mod console_browser;
mod faults;
mod faults_sigterm;
mod fuzz_decode;
mod fuzz_requests;
mod governor_props;
mod grpc_python;
mod grpc_teleop;
mod grpc_teleop_robots;
mod grpc_unary;
mod h2raw;
mod hostile;
mod http_api;
mod http_hands;
mod http_keypoints;
mod http_pose;
mod http_robots;
mod http_sides;
mod ik_eval;
mod jpeg_decode;
mod labels;
mod operator;
mod operator_hostile;
#[allow(dead_code)]
mod process;
mod replicas;
mod replicas_stop_all;
mod retarget_cases;
mod security_cost;
mod slow_clients;
mod slow_grpc;
mod teleop_fill_safety;
mod teleop_lane;
mod teleop_support;
mod tls;
