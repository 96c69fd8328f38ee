//! The BlazePose landmark stage (`pose_landmark_by_roi_cpu.pbtxt` and its post-processing):
//! crop, decode, heatmap refinement, projection to the image, world landmarks.

use crate::vision::detection::sigmoid;
use crate::vision::image::RgbImage;
use crate::vision::rect::{NormRect, Padding};
use crate::vision::warp::{roi_to_tensor, Border, ValueRange};

use super::topology::{BODY_LANDMARKS, MODEL_LANDMARKS};

/// The landmark model's square input side.
pub const INPUT_SIZE: usize = 256;
const HEATMAP_SIZE: usize = 64;
const HEATMAP_KERNEL: usize = 7;
const HEATMAP_MIN_CONFIDENCE: f32 = 0.5;

/// A landmark in normalised image coordinates; `z` is on the scale of `x`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Landmark {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub visibility: f32,
    pub presence: f32,
}

/// One person's landmarks.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseLandmarks {
    /// The pose flag: the model's confidence that a person fills the ROI.
    pub score: f32,
    /// The ROI the landmarks were computed in.
    pub roi: NormRect,
    /// 33 body landmarks.
    pub landmarks: Vec<Landmark>,
    /// The 2 auxiliary landmarks that seed the next frame's ROI (streams).
    pub auxiliary: Vec<Landmark>,
    /// 33 world landmarks in metres, origin between the hips, ROI rotation applied.
    pub world: Vec<[f32; 3]>,
}

/// The ROI warped to 256×256 in [0, 1] with a replicated border; the padding is zero for
/// the square ROIs the detector produces but is kept for generality.
pub fn preprocess(image: &RgbImage, roi: &NormRect) -> (Vec<f32>, Padding) {
    crop(image, roi, INPUT_SIZE)
}

/// A landmark model's input: the ROI warped to `size`² in [0, 1], replicated border (both
/// the body's and the hand's landmark graphs crop this way).
pub fn crop(image: &RgbImage, roi: &NormRect, size: usize) -> (Vec<f32>, Padding) {
    roi_to_tensor(
        image,
        roi,
        size,
        Border::Replicate,
        ValueRange { lo: 0.0, hi: 1.0 },
    )
}

/// Raw outputs of one landmark-model run for one item.
pub struct RawLandmarks<'a> {
    /// 39×5: x, y, z (pixels of the 256 input), visibility and presence logits.
    pub landmarks: &'a [f32],
    /// The pose flag (already a probability).
    pub flag: f32,
    /// 64×64×39 heatmap logits, HWC.
    pub heatmap: &'a [f32],
    /// 39×3 world coordinates in metres.
    pub world: &'a [f32],
}

/// Decodes one run. `None` when the pose flag is below `min_presence` (no person) or the
/// outputs are not the expected size.
pub fn decode(
    raw: &RawLandmarks,
    roi: &NormRect,
    padding: &Padding,
    min_presence: f32,
) -> Option<PoseLandmarks> {
    // NaN flags fail `>=` and count as no person.
    let present = raw.flag >= min_presence;
    if !present
        || raw.landmarks.len() != MODEL_LANDMARKS * 5
        || raw.heatmap.len() != HEATMAP_SIZE * HEATMAP_SIZE * MODEL_LANDMARKS
        || raw.world.len() != MODEL_LANDMARKS * 3
    {
        return None;
    }
    let size = INPUT_SIZE as f32;
    let mut lms: Vec<Landmark> = raw
        .landmarks
        .chunks_exact(5)
        .map(|v| Landmark {
            x: v[0] / size,
            y: v[1] / size,
            z: v[2] / size,
            visibility: sigmoid(v[3]),
            presence: sigmoid(v[4]),
        })
        .collect();
    refine_from_heatmap(&mut lms, raw.heatmap);
    for lm in &mut lms {
        [lm.x, lm.y, lm.z] = roi.project([lm.x, lm.y, lm.z], padding);
    }
    let world = raw
        .world
        .chunks_exact(3)
        .take(BODY_LANDMARKS)
        .map(|v| roi.unrotate_world([v[0], v[1], v[2]]))
        .collect();
    let auxiliary = lms[BODY_LANDMARKS..BODY_LANDMARKS + 2].to_vec();
    lms.truncate(BODY_LANDMARKS);
    Some(PoseLandmarks {
        score: raw.flag,
        roi: *roi,
        landmarks: lms,
        auxiliary,
        world,
    })
}

/// MediaPipe's `RefineLandmarksFromHeatmapCalculator`: each landmark's x, y become the
/// confidence-weighted mean of the heatmap cells in a 7×7 window around it, when the
/// window's peak confidence is at least 0.5. Cell indices are averaged as integers
/// (col/64, not (col+0.5)/64), as MediaPipe does.
fn refine_from_heatmap(lms: &mut [Landmark], heatmap: &[f32]) {
    let (n, side) = (lms.len(), HEATMAP_SIZE as i64);
    let offset = ((HEATMAP_KERNEL - 1) / 2) as i64;
    for (i, lm) in lms.iter_mut().enumerate() {
        // Truncation toward zero, like the C++ int cast.
        let (col, row) = ((lm.x * side as f32) as i64, (lm.y * side as f32) as i64);
        if !(0..side).contains(&col) || !(0..side).contains(&row) {
            continue;
        }
        let (mut sum, mut max, mut wx, mut wy) = (0.0f32, 0.0f32, 0.0f32, 0.0f32);
        for r in (row - offset).max(0)..(row + offset + 1).min(side) {
            for c in (col - offset).max(0)..(col + offset + 1).min(side) {
                let conf = sigmoid(heatmap[(r * side + c) as usize * n + i]);
                sum += conf;
                max = max.max(conf);
                wx += c as f32 * conf;
                wy += r as f32 * conf;
            }
        }
        if max >= HEATMAP_MIN_CONFIDENCE && sum > 0.0 {
            lm.x = wx / side as f32 / sum;
            lm.y = wy / side as f32 / sum;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw_with(x: f32, y: f32) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let mut lms = vec![0.0; MODEL_LANDMARKS * 5];
        for row in lms.chunks_exact_mut(5) {
            row[0] = x;
            row[1] = y;
        }
        let heat = vec![-20.0; HEATMAP_SIZE * HEATMAP_SIZE * MODEL_LANDMARKS];
        let mut world = vec![0.0; MODEL_LANDMARKS * 3];
        world[0] = 1.0;
        (lms, heat, world)
    }

    #[test]
    fn projection_with_rotation_and_world_rotation() {
        let (lms, heat, world) = raw_with(192.0, 128.0); // 0.25 right of the ROI centre
        let raw = RawLandmarks {
            landmarks: &lms,
            flag: 0.9,
            heatmap: &heat,
            world: &world,
        };
        let roi = NormRect {
            x_center: 0.5,
            y_center: 0.5,
            width: 0.4,
            height: 0.4,
            rotation: std::f32::consts::FRAC_PI_2,
        };
        let out = decode(&raw, &roi, &Padding::default(), 0.5).unwrap();
        // A quarter turn clockwise (y down) moves "right of centre" to "below centre".
        assert!((out.landmarks[0].x - 0.5).abs() < 1e-6 && (out.landmarks[0].y - 0.6).abs() < 1e-6);
        assert!(out.world[0][0].abs() < 1e-6 && (out.world[0][1] - 1.0).abs() < 1e-6);
        assert_eq!(out.landmarks.len(), 33);
        assert_eq!(out.auxiliary.len(), 2);
        assert!((out.landmarks[0].visibility - 0.5).abs() < 1e-6);
    }

    #[test]
    fn low_pose_flag_means_no_person() {
        let (lms, heat, world) = raw_with(0.0, 0.0);
        let raw = RawLandmarks {
            landmarks: &lms,
            flag: 0.4,
            heatmap: &heat,
            world: &world,
        };
        assert!(decode(&raw, &NormRect::FULL_IMAGE, &Padding::default(), 0.5).is_none());
        let raw = RawLandmarks {
            landmarks: &lms,
            flag: f32::NAN,
            heatmap: &heat,
            world: &world,
        };
        assert!(decode(&raw, &NormRect::FULL_IMAGE, &Padding::default(), 0.5).is_none());
    }

    #[test]
    fn heatmap_refinement_averages_cell_indices_only_when_confident() {
        let mut lms = vec![
            Landmark {
                x: 0.5,
                y: 0.5,
                z: 0.0,
                visibility: 1.0,
                presence: 1.0
            };
            2
        ];
        let mut heat = vec![-20.0; HEATMAP_SIZE * HEATMAP_SIZE * 2];
        // Landmark 0: one confident cell at (row 33, col 30) → x = 30/64, y = 33/64.
        heat[(33 * HEATMAP_SIZE + 30) * 2] = 20.0;
        // Landmark 1: a weak peak (sigmoid(0) = 0.5 is enough; just below is not).
        heat[(33 * HEATMAP_SIZE + 30) * 2 + 1] = -0.01;
        refine_from_heatmap(&mut lms, &heat);
        assert!((lms[0].x - 30.0 / 64.0).abs() < 1e-4 && (lms[0].y - 33.0 / 64.0).abs() < 1e-4);
        assert_eq!((lms[1].x, lms[1].y), (0.5, 0.5));
    }
}
