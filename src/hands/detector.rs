//! The palm detector (`palm_detection_cpu.pbtxt`) and the detection → hand ROI step
//! (`palm_detection_detection_to_roi.pbtxt`).

use crate::pose::detector::alignment_roi_with;
use crate::vision::detection::{Detection, SsdDetector, SsdSpec};
use crate::vision::rect::{normalize_radians, NormRect, RectTransform};
use crate::vision::warp::ValueRange;

/// The detector's square input side.
pub const INPUT_SIZE: usize = 192;
/// Wrist (kp0) → middle-finger MCP (kp2), scaled ×2.6 and shifted half a side towards the
/// fingers, squared.
const ROI_TRANSFORM: RectTransform = RectTransform {
    scale_x: 2.6,
    scale_y: 2.6,
    shift_x: 0.0,
    shift_y: -0.5,
    square_long: true,
};

/// MediaPipe's palm detector (`palm_detection_cpu.pbtxt`): 192×192 in [0, 1], 2016
/// anchors, seven keypoints. Build it with [`SsdDetector::mediapipe`].
pub const SPEC: SsdSpec = SsdSpec {
    input_size: INPUT_SIZE,
    strides: &[8, 16, 16, 16],
    num_keypoints: 7,
    range: ValueRange { lo: 0.0, hi: 1.0 },
    anchors: 2016,
};

/// The palm detector with `min_score` as `min_detection_confidence`.
pub fn palm_detector(min_score: f32) -> SsdDetector {
    SsdDetector::mediapipe(&SPEC, min_score)
}

/// The hand ROI of a palm detection: its box, rotated so that the wrist (kp0) → middle
/// MCP (kp2) points up, then ×2.6, shifted half a side towards the fingers, squared.
pub fn palm_to_roi(d: &Detection, width: u32, height: u32) -> NormRect {
    let (w, h) = (width as f32, height as f32);
    let [x0, y0] = d.keypoints[0];
    let [x2, y2] = d.keypoints[2];
    let angle = (-(y2 - y0) * h).atan2((x2 - x0) * w);
    let rect = NormRect {
        x_center: d.xmin + d.width / 2.0,
        y_center: d.ymin + d.height / 2.0,
        width: d.width,
        height: d.height,
        rotation: normalize_radians(std::f32::consts::FRAC_PI_2 - angle),
    };
    rect.transform(width, height, &ROI_TRANSFORM)
}

/// The hand ROI from the body's wrist, pinky and index keypoints (normalised image
/// coordinates), as MediaPipe Holistic places it (`HandDetectionsFromPoseToRectsCalculator`,
/// then ×2.7, shift −0.1, squared): centred on the estimated middle-finger base
/// m = (2·index + pinky)/3, 2·|m − wrist| on a side, turned so the fingers point up.
pub fn pose_to_roi(
    wrist: [f32; 2],
    pinky: [f32; 2],
    index: [f32; 2],
    width: u32,
    height: u32,
) -> NormRect {
    let m = [
        (2.0 * index[0] + pinky[0]) / 3.0,
        (2.0 * index[1] + pinky[1]) / 3.0,
    ];
    let ahead = [2.0 * m[0] - wrist[0], 2.0 * m[1] - wrist[1]];
    alignment_roi_with(m, ahead, 2.0, width, height, &FROM_POSE_TRANSFORM)
}

const FROM_POSE_TRANSFORM: RectTransform = RectTransform {
    scale_x: 2.7,
    scale_y: 2.7,
    shift_x: 0.0,
    shift_y: -0.1,
    square_long: true,
};

/// The 12 landmarks MediaPipe's `HandLandmarksToRectCalculator` bounds: the wrist, the
/// thumb's first three, and the first two of each finger.
const ROI_LANDMARKS: [usize; 12] = [0, 1, 2, 3, 5, 6, 9, 10, 13, 14, 17, 18];

const FROM_LANDMARKS_TRANSFORM: RectTransform = RectTransform {
    scale_x: 2.0,
    scale_y: 2.0,
    shift_x: 0.0,
    shift_y: -0.1,
    square_long: true,
};

/// The next hand ROI from a hand's landmarks (normalised image coordinates), as
/// `hand_landmark_landmarks_to_roi.pbtxt` computes it: rotated so that the wrist → the
/// mean of the index, middle and ring MCPs points up; the rotated bounding box of
/// `ROI_LANDMARKS`; ×2, shifted a tenth towards the fingers, squared. Streams track hands
/// with it, and a ROI placed from the body is refined with it.
pub fn landmarks_to_roi(lm: &[[f32; 3]], width: u32, height: u32) -> Option<NormRect> {
    if lm.len() != super::topology::HAND_LANDMARKS {
        return None;
    }
    let (w, h) = (width as f32, height as f32);
    let (x0, y0) = (lm[0][0] * w, lm[0][1] * h);
    let mid = |i: usize| {
        let x = ((lm[5][i] + lm[13][i]) / 2.0 + lm[9][i]) / 2.0;
        if i == 0 {
            x * w
        } else {
            x * h
        }
    };
    let (x1, y1) = (mid(0), mid(1));
    let rotation = normalize_radians(std::f32::consts::FRAC_PI_2 - (-(y1 - y0)).atan2(x1 - x0));
    let reverse = normalize_radians(-rotation);
    let pts: Vec<[f32; 2]> = ROI_LANDMARKS
        .iter()
        .map(|&i| [lm[i][0], lm[i][1]])
        .collect();
    let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
    for p in &pts {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let center = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
    let (sin_r, cos_r) = reverse.sin_cos();
    let (mut plo, mut phi) = ([f32::MAX; 2], [f32::MIN; 2]);
    for p in &pts {
        let (x, y) = ((p[0] - center[0]) * w, (p[1] - center[1]) * h);
        let q = [x * cos_r - y * sin_r, x * sin_r + y * cos_r];
        for k in 0..2 {
            plo[k] = plo[k].min(q[k]);
            phi[k] = phi[k].max(q[k]);
        }
    }
    let pc = [(plo[0] + phi[0]) / 2.0, (plo[1] + phi[1]) / 2.0];
    let (sin, cos) = rotation.sin_cos();
    let rect = NormRect {
        x_center: (pc[0] * cos - pc[1] * sin + w * center[0]) / w,
        y_center: (pc[0] * sin + pc[1] * cos + h * center[1]) / h,
        width: (phi[0] - plo[0]) / w,
        height: (phi[1] - plo[1]) / h,
        rotation,
    };
    let ok = rect.width > 0.0 && rect.height > 0.0 && rect.x_center.is_finite();
    ok.then(|| rect.transform(width, height, &FROM_LANDMARKS_TRANSFORM))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_palm_anchors_are_2016_in_row_major_cells() {
        let a = crate::vision::anchors::generate(&SPEC.anchor_options());
        assert_eq!(a.len(), SPEC.anchors);
        assert_eq!(a.len(), 24 * 24 * 2 + 12 * 12 * 6);
        assert_eq!(a[0].x_center, 0.5 / 24.0);
        assert_eq!(
            a[2].x_center,
            1.5 / 24.0,
            "two anchors per cell, then the next column"
        );
        assert_eq!(a[24 * 24 * 2].x_center, 0.5 / 12.0);
    }
}
