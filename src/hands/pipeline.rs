//! The palm detector and the hand landmark model: the shared detector → ROI → landmarks
//! core ([`crate::roi`]) with MediaPipe Hands' ROI rule and decode.

use crate::batch::ItemResult;
use crate::roi::{output, LandmarkModel, PipelineError, RoiPipeline};
use crate::vision::rect::{NormRect, Padding};

use super::detector::palm_to_roi;
use super::landmarks::{self, HandLandmarks};

/// Palm detector outputs, in the order the batcher returns them.
pub const PALM_OUTPUTS: &[&str] = &["boxes", "scores"];
/// Hand landmark outputs read, in order.
pub const HAND_OUTPUTS: &[&str] = &["landmarks", "hand_flag", "handedness", "world_landmarks"];

/// MediaPipe Hands' part of the pipeline: the ROI from a palm's box and its wrist →
/// middle-finger keypoints, the landmark model's four outputs.
pub static MEDIAPIPE_HAND: LandmarkModel<HandLandmarks> = LandmarkModel {
    detector: "palm",
    roi: palm_to_roi,
    preprocess: landmarks::preprocess,
    decode,
};

fn decode(
    item: &mut ItemResult,
    roi: &NormRect,
    padding: &Padding,
    min_presence: f32,
) -> Result<Option<HandLandmarks>, PipelineError> {
    let mut take = |i| output(item, i, "hand");
    let (lms, flag, side, world) = (take(0)?, take(1)?, take(2)?, take(3)?);
    // An empty flag counts as no hand; an empty handedness (NaN) is refused by decode.
    let flag = flag.first().copied().unwrap_or(0.0);
    let side = side.first().copied().unwrap_or(f32::NAN);
    let hand = landmarks::decode(&lms, flag, side, &world, roi, padding, min_presence);
    Ok(hand)
}

/// The palm detector and the hand landmark model behind their batchers; `in_rois` runs
/// the landmark model on ROIs placed from the body's wrists or tracked from the last frame.
pub type HandPipeline = RoiPipeline<HandLandmarks>;
