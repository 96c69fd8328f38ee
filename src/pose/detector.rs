//! The BlazePose detector stage (`pose_detection_cpu.pbtxt`) and the detection → ROI step
//! (`pose_detection_to_roi.pbtxt`).

use crate::vision::detection::{Detection, SsdDetector, SsdSpec};
use crate::vision::rect::{normalize_radians, NormRect, RectTransform};
use crate::vision::warp::ValueRange;

/// The detector's square input side.
pub const INPUT_SIZE: usize = 224;
/// kp0 → kp1 should point up: 90° in MediaPipe's convention.
const TARGET_ANGLE: f32 = std::f32::consts::FRAC_PI_2;
const ROI_TRANSFORM: RectTransform = RectTransform {
    scale_x: 1.25,
    scale_y: 1.25,
    shift_x: 0.0,
    shift_y: 0.0,
    square_long: true,
};

/// BlazePose's detector (`pose_detection_cpu.pbtxt`): 224×224 in [-1, 1], 2254 anchors,
/// four keypoints (mid-hip, scale point, and two unused). Build it with
/// [`SsdDetector::mediapipe`].
pub const SPEC: SsdSpec = SsdSpec {
    input_size: INPUT_SIZE,
    strides: &[8, 16, 32, 32, 32],
    num_keypoints: 4,
    range: ValueRange { lo: -1.0, hi: 1.0 },
    anchors: 2254,
};

/// The pose detector with `min_score` as `min_detection_confidence`.
pub fn pose_detector(min_score: f32) -> SsdDetector {
    SsdDetector::mediapipe(&SPEC, min_score)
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
    fn the_pose_anchors_are_2254() {
        assert_eq!(pose_detector(0.5).anchor_count(), SPEC.anchors);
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
