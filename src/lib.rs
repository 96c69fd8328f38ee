//! posebridge: camera frames or 3D keypoints in; body keypoints, IK-filled joints and
//! safe robot commands out.
//!
//! Layout: [`vision`] (image maths), [`runtime`] (ONNX Runtime), [`batch`] (the dynamic
//! batcher), [`pose`] (BlazePose), [`ik`] (occlusion fill), [`robot`] (URDF, kinematics,
//! retargeting), [`safety`] (the governor and plausibility checks), [`teleop`] (stream
//! sessions), [`engine`] (the transport-neutral core), [`api`] (HTTP and gRPC), [`server`] (the listeners),
//! [`config`], [`metrics`].

pub mod api;
pub mod auth;
pub mod batch;
pub mod config;
pub mod engine;
pub mod hands;
pub mod ik;
pub mod metrics;
pub mod pose;
pub mod request;
pub mod robot;
pub mod runtime;
pub mod safety;
pub mod server;
pub mod teleop;
pub mod vision;
