//! Image maths shared by the pose and hand pipelines: decoding with limits, the
//! corner-mapped warp, SSD anchors, detection decoding and NMS, ROI rectangles.

pub mod anchors;
pub mod budget;
pub mod detection;
pub mod image;
pub mod jpeg;
pub mod orientation;
pub mod png;
pub mod rect;
pub mod warp;

#[cfg(test)]
mod decode_tests;
#[cfg(test)]
#[cfg(test)]
pub(crate) mod test_frames;
