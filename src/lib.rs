//! posebridge: camera frames or 3D keypoints in; body keypoints and (as the pipeline grows)
//! IK-filled joints and safe robot commands out.
//!
//! Layout: [`vision`] (image maths), [`runtime`] (ONNX Runtime), [`batch`] (the dynamic
//! batcher), [`pose`] (BlazePose), [`engine`] (the transport-neutral core), [`api`] (HTTP),
//! [`config`], [`metrics`].

pub mod api;
pub mod batch;
pub mod config;
pub mod engine;
pub mod ik;
pub mod metrics;
pub mod pose;
pub mod robot;
pub mod runtime;
pub mod safety;
pub mod vision;
