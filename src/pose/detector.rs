//! The BlazePose detector stage (`pose_detection_cpu.pbtxt`) and the detection → ROI step
//! (`pose_detection_to_roi.pbtxt`).

use crate::vision::anchors::AnchorOptions;
use crate::vision::detection::{DecodeOptions, Detection, SsdDetector};
use crate::vision::rect::{normalize_radians, NormRect, RectTransform};
use crate::vision::warp::ValueRange;

/// The detector's square input side.
pub const INPUT_SIZE: usize = 224;
const NUM_BOXES: usize = 2254;
const NMS_IOU: f32 = 0.3;
/// kp0 → kp1 should point up: 90° in MediaPipe's convention.
const TARGET_ANGLE: f32 = std::f32::consts::FRAC_PI_2;
const ROI_TRANSFORM: RectTransform = RectTransform {
    scale_x: 1.25,
    scale_y: 1.25,
    shift_x: 0.0,
    shift_y: 0.0,
    square_long: true,
};

/// The pose detector: an [`SsdDetector`] with BlazePose's anchors and decode options, on
/// 224×224 in [-1, 1].
pub struct PoseDetector(SsdDetector);

impl std::ops::Deref for PoseDetector {
    type Target = SsdDetector;
    fn deref(&self) -> &SsdDetector {
        &self.0
    }
}

impl PoseDetector {
    /// `min_score` is MediaPipe's `min_detection_confidence` (Python default 0.5).
    pub fn new(min_score: f32) -> Self {
        let anchors = AnchorOptions {
            input_width: INPUT_SIZE as u32,
            input_height: INPUT_SIZE as u32,
            min_scale: 0.1484375,
            max_scale: 0.75,
            anchor_offset_x: 0.5,
            anchor_offset_y: 0.5,
            strides: vec![8, 16, 32, 32, 32],
            aspect_ratios: vec![1.0],
            interpolated_scale_aspect_ratio: 1.0,
            fixed_anchor_size: true,
        };
        let decode = DecodeOptions {
            num_coords: 12,
            box_coord_offset: 0,
            keypoint_coord_offset: 4,
            num_keypoints: 4,
            num_values_per_keypoint: 2,
            scale: INPUT_SIZE as f32,
            score_clipping_thresh: 100.0,
            min_score,
        };
        let range = ValueRange { lo: -1.0, hi: 1.0 };
        let detector = SsdDetector::new(&anchors, decode, range, NMS_IOU);
        debug_assert_eq!(detector.anchor_count(), NUM_BOXES);
        Self(detector)
    }
}

/// The landmark ROI of a detection: centred on the mid-hip (kp0), side twice the distance
/// to kp1, rotated so kp0→kp1 points up, then ×1.25 and squared on the long side.
/// Distances and angles are taken in pixels.
pub fn detection_to_roi(d: &Detection, width: u32, height: u32) -> NormRect {
    alignment_roi(d.keypoints[0], d.keypoints[1], width, height)
}

/// The ROI from two alignment points in normalised coordinates: the centre and the scale
/// point. The detector's first two keypoints give the first frame's ROI; the landmark
/// model's two auxiliary landmarks give the next frame's (MediaPipe's
/// `pose_landmarks_to_roi`: the same alignment, ×1.25, squared on the long side).
pub fn alignment_roi(center: [f32; 2], scale: [f32; 2], width: u32, height: u32) -> NormRect {
    alignment_roi_with(center, scale, 2.0, width, height, &ROI_TRANSFORM)
}

/// A ROI centred on `center`, `side_factor` × |scale − center| on a side (pixels), rotated
/// so that center → scale points up, then `transform`ed. The pose's ROI (`side_factor` 2,
/// ×1.25) and the hand's from a palm (kp0 → kp2, ×2.6, shift −0.5) are both this.
pub fn alignment_roi_with(
    center: [f32; 2],
    scale: [f32; 2],
    side_factor: f32,
    width: u32,
    height: u32,
    transform: &RectTransform,
) -> NormRect {
    let (w, h) = (width as f32, height as f32);
    let [x0, y0] = [center[0] * w, center[1] * h];
    let [x1, y1] = [scale[0] * w, scale[1] * h];
    let size = ((x1 - x0).powi(2) + (y1 - y0).powi(2)).sqrt() * side_factor;
    let rotation = normalize_radians(TARGET_ANGLE - (-(y1 - y0)).atan2(x1 - x0));
    let raw = NormRect {
        x_center: x0 / w,
        y_center: y0 / h,
        width: size / w,
        height: size / h,
        rotation,
    };
    raw.transform(width, height, transform)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A detection whose first two keypoints are `kp0` and `kp1`.
    fn with_keypoints(kp0: [f32; 2], kp1: [f32; 2]) -> Detection {
        Detection {
            score: 0.9,
            xmin: 0.0,
            ymin: 0.0,
            width: 0.0,
            height: 0.0,
            keypoints: vec![kp0, kp1, [0.0; 2], [0.0; 2]],
        }
    }

    #[test]
    fn upright_person_gets_an_unrotated_square_roi() {
        // Hip at the centre of a 200×100 image, the scale point 20 px straight above it.
        let d = with_keypoints([0.5, 0.5], [0.5, 0.3]);
        let roi = detection_to_roi(&d, 200, 100);
        assert!(roi.rotation.abs() < 1e-6);
        // side = 2·20 px ×1.25 = 50 px.
        assert!(
            (roi.width * 200.0 - 50.0).abs() < 1e-4 && (roi.height * 100.0 - 50.0).abs() < 1e-4
        );
    }

    #[test]
    fn lying_person_is_rotated() {
        // The scale point to the right of the hip: the body points right.
        let d = with_keypoints([0.5, 0.5], [0.7, 0.5]);
        let roi = detection_to_roi(&d, 100, 100);
        assert!(
            (roi.rotation - std::f32::consts::FRAC_PI_2).abs() < 1e-6,
            "{}",
            roi.rotation
        );
    }
}
