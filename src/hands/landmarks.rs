//! The hand landmark stage (`hand_landmark_cpu.pbtxt`): ROI crop, 21 landmarks projected
//! into the image, the hand flag, handedness and world landmarks.

use serde::Serialize;

use super::topology::HAND_LANDMARKS;
use crate::vision::image::RgbImage;
use crate::vision::rect::{NormRect, Padding};

/// The landmark model's square input side.
pub const INPUT_SIZE: usize = 224;

/// Which hand, as MediaPipe labels it. MediaPipe assumes a mirrored (selfie) image, so
/// on an unmirrored camera image `Left` is the person's right hand.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum Handedness {
    Left,
    Right,
}

impl Handedness {
    /// The label MediaPipe gives the person's `side` hand on an unmirrored camera image.
    ///
    /// ```
    /// use posebridge::{hands::landmarks::Handedness, pose::topology::Side};
    /// assert_eq!(Handedness::of(Side::Right), Handedness::Left);
    /// ```
    pub fn of(side: crate::pose::topology::Side) -> Self {
        match side {
            crate::pose::topology::Side::Right => Handedness::Left,
            crate::pose::topology::Side::Left => Handedness::Right,
        }
    }
}

/// One hand.
#[derive(Clone, Debug, PartialEq)]
pub struct HandLandmarks {
    /// The hand flag: the model's confidence that a hand fills the ROI.
    pub score: f32,
    pub handedness: Handedness,
    /// The handedness classifier's confidence in `handedness`, in [0.5, 1].
    pub handedness_score: f32,
    pub roi: NormRect,
    /// 21 landmarks, normalised image coordinates; z on the scale of x.
    pub landmarks: Vec<[f32; 3]>,
    /// 21 world landmarks in metres, origin near the hand's centre.
    pub world: Vec<[f32; 3]>,
}

/// The ROI warped to 224×224 in [0, 1] with a replicated border.
pub fn preprocess(image: &RgbImage, roi: &NormRect) -> (Vec<f32>, Padding) {
    crate::pose::landmarks::crop(image, roi, INPUT_SIZE)
}

/// Decodes one run: landmarks (21×3, pixels of the 224 input), the hand flag and the
/// handedness (both probabilities already; the latter of `Left`), world landmarks (21×3, metres). `None` when the
/// flag is below `min_presence` (MediaPipe's `min_tracking_confidence`) or the outputs are
/// malformed.
///
/// ```
/// use posebridge::hands::landmarks::{decode, Handedness};
/// use posebridge::vision::rect::{NormRect, Padding};
/// let lms = [112.0f32; 63]; // every landmark at the tensor's centre
/// let roi = NormRect { x_center: 0.3, y_center: 0.6, width: 0.2, height: 0.2, rotation: 0.0 };
/// let h = decode(&lms, 0.9, 0.2, &[0.0; 63], &roi, &Padding::default(), 0.5).unwrap();
/// assert!((h.landmarks[0][0] - 0.3).abs() < 1e-6 && (h.landmarks[0][1] - 0.6).abs() < 1e-6);
/// assert_eq!(h.handedness, Handedness::Right); // a score below 0.5
/// assert!(decode(&lms, 0.4, 0.2, &[0.0; 63], &roi, &Padding::default(), 0.5).is_none());
/// ```
pub fn decode(
    landmarks: &[f32],
    flag: f32,
    handedness: f32,
    world: &[f32],
    roi: &NormRect,
    padding: &Padding,
    min_presence: f32,
) -> Option<HandLandmarks> {
    let present = flag >= min_presence && handedness.is_finite();
    if !present || landmarks.len() != HAND_LANDMARKS * 3 || world.len() != HAND_LANDMARKS * 3 {
        return None;
    }
    let size = INPUT_SIZE as f32;
    // The model's score is of the hand MediaPipe labels `Left` (checked against
    // `mp.solutions.hands` on the fixtures: tests/it/http_hands.rs).
    let (label, score) = if handedness > 0.5 {
        (Handedness::Left, handedness)
    } else {
        (Handedness::Right, 1.0 - handedness)
    };
    Some(HandLandmarks {
        score: flag,
        handedness: label,
        handedness_score: score,
        roi: *roi,
        landmarks: landmarks
            .chunks_exact(3)
            .map(|v| roi.project([v[0] / size, v[1] / size, v[2] / size], padding))
            .collect(),
        world: world
            .chunks_exact(3)
            .map(|v| roi.unrotate_world([v[0], v[1], v[2]]))
            .collect(),
    })
}
