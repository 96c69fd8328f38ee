//! The BlazePose pipeline: detector → ROI → landmarks, following MediaPipe's graphs.

pub mod detector;
pub mod landmarks;
pub mod pipeline;
pub mod topology;
