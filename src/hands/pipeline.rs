//! The palm detector and the hand landmark model: the shared detector → ROI → landmarks
//! core ([`crate::roi`]) with MediaPipe Hands' ROI rule and decode.

use crate::roi::{LandmarkModel, RoiPipeline, Run};

use super::detector::palm_to_roi;
use super::landmarks::{self, HandLandmarks};

/// Palm detector outputs, in the order the batcher returns them.
pub const PALM_OUTPUTS: &[&str] = &["boxes", "scores"];
/// Hand landmark outputs read, in order.
pub const HAND_OUTPUTS: &[&str] = &["landmarks", "hand_flag", "handedness", "world_landmarks"];

/// MediaPipe Hands' part of the pipeline: the ROI from a palm's box and its wrist →
/// middle-finger keypoints, the landmark model's four outputs.
pub static MEDIAPIPE_HAND: LandmarkModel<HandLandmarks> = LandmarkModel::new(
    ["palm", "hand"],
    HAND_OUTPUTS,
    palm_to_roi,
    landmarks::preprocess,
    decode,
);

fn decode(run: &Run) -> Option<HandLandmarks> {
    let [lms, _, handedness, world] = run.outputs.as_slice() else {
        return None;
    };
    // An empty handedness (NaN) is refused by decode, as an empty flag (0) is.
    let side = handedness.first().copied().unwrap_or(f32::NAN);
    let (roi, padding) = (&run.roi, &run.padding);
    landmarks::decode(lms, run.flag, side, world, roi, padding, run.min_presence)
}

/// The palm detector and the hand landmark model behind their batchers; `in_rois` runs
/// the landmark model on ROIs placed from the body's wrists or tracked from the last frame.
pub type HandPipeline = RoiPipeline<HandLandmarks>;
