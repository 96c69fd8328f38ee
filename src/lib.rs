//! posebridge: camera frames or 3D keypoints in; body keypoints, IK-filled joints and
//! safe robot commands out.
//!
//! Layout: [`vision`] (image maths), [`runtime`] (ONNX Runtime), [`batch`] (the dynamic
//! batcher), [`roi`] (the detector → ROI → landmarks core), [`pose`] (BlazePose), [`hands`], [`ik`] (occlusion fill), [`robot`] (URDF, kinematics,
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
pub mod roi;
pub mod runtime;
pub mod safety;
// The listeners mount the REST transport.
#[cfg(feature = "openapi")]
pub mod server;
pub mod teleop;
pub mod vision;
