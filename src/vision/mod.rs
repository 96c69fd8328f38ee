//! Image maths shared by the pose and hand pipelines: decoding with limits, the
//! corner-mapped warp, SSD anchors, detection decoding and NMS, ROI rectangles.

pub mod anchors;
pub mod detection;
pub mod image;
pub mod rect;
pub mod warp;
