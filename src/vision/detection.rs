//! SSD detection decoding, weighted non-maximum suppression and letterbox removal, as
//! MediaPipe's `TensorsToDetectionsCalculator`, `NonMaxSuppressionCalculator` (WEIGHTED,
//! IoU) and `DetectionLetterboxRemovalCalculator` do them.

use super::anchors::{self, Anchor, AnchorOptions};
use super::image::RgbImage;
use super::rect::{NormRect, Padding};
use super::warp::{roi_to_tensor, Border, ValueRange};

/// A detection in normalised coordinates of the tensor (or, after letterbox removal, of
/// the image): a box and the detector's keypoints.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    pub score: f32,
    pub xmin: f32,
    pub ymin: f32,
    pub width: f32,
    pub height: f32,
    pub keypoints: Vec<[f32; 2]>,
}

/// The `TensorsToDetectionsCalculatorOptions` of one detector.
#[derive(Clone, Debug, PartialEq)]
pub struct DecodeOptions {
    pub num_coords: usize,
    pub box_coord_offset: usize,
    pub keypoint_coord_offset: usize,
    pub num_keypoints: usize,
    pub num_values_per_keypoint: usize,
    /// x/y/w/h scale: the input tensor's side.
    pub scale: f32,
    pub score_clipping_thresh: f32,
    pub min_score: f32,
}

/// The logistic function.
///
/// ```
/// use posebridge::vision::detection::sigmoid;
/// assert_eq!(sigmoid(0.0), 0.5);
/// assert!(sigmoid(-100.0) < 1e-40 && sigmoid(100.0) == 1.0);
/// ```
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Decodes raw boxes (`anchors.len() × num_coords`, x/y/w/h order) and raw scores
/// (`anchors.len()`) into the detections scoring at least `min_score`.
pub fn decode(
    raw_boxes: &[f32],
    raw_scores: &[f32],
    anchors: &[Anchor],
    o: &DecodeOptions,
) -> Vec<Detection> {
    let mut out = Vec::new();
    for (i, anchor) in anchors.iter().enumerate() {
        let clip = o.score_clipping_thresh;
        let score = sigmoid(raw_scores[i].clamp(-clip, clip));
        // NaN scores fail this comparison and are dropped with the low ones.
        let keep = score >= o.min_score;
        if !keep {
            continue;
        }
        let raw = &raw_boxes[i * o.num_coords..(i + 1) * o.num_coords];
        let b = o.box_coord_offset;
        let x_center = raw[b] / o.scale * anchor.width + anchor.x_center;
        let y_center = raw[b + 1] / o.scale * anchor.height + anchor.y_center;
        let w = raw[b + 2] / o.scale * anchor.width;
        let h = raw[b + 3] / o.scale * anchor.height;
        let keypoints = (0..o.num_keypoints)
            .map(|k| {
                let off = o.keypoint_coord_offset + k * o.num_values_per_keypoint;
                [
                    raw[off] / o.scale * anchor.width + anchor.x_center,
                    raw[off + 1] / o.scale * anchor.height + anchor.y_center,
                ]
            })
            .collect();
        out.push(Detection {
            score,
            xmin: x_center - w / 2.0,
            ymin: y_center - h / 2.0,
            width: w,
            height: h,
            keypoints,
        });
    }
    out
}

/// Intersection over union of two boxes; 0 when they do not overlap.
///
/// ```
/// use posebridge::vision::detection::{iou, Detection};
/// let d = |x: f32| Detection { score: 1.0, xmin: x, ymin: 0.0, width: 1.0, height: 1.0, keypoints: vec![] };
/// assert_eq!(iou(&d(0.0), &d(0.0)), 1.0);
/// assert_eq!(iou(&d(0.0), &d(0.5)), 1.0 / 3.0);
/// assert_eq!(iou(&d(0.0), &d(1.0)), 0.0); // touching edges do not intersect
/// ```
pub fn iou(a: &Detection, b: &Detection) -> f32 {
    let ix = (a.xmin + a.width).min(b.xmin + b.width) - a.xmin.max(b.xmin);
    let iy = (a.ymin + a.height).min(b.ymin + b.height) - a.ymin.max(b.ymin);
    if ix <= 0.0 || iy <= 0.0 {
        return 0.0;
    }
    let inter = ix * iy;
    let union = a.width * a.height + b.width * b.height - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// Weighted NMS: the best detection absorbs every detection overlapping it by more than
/// `iou_threshold`, its box and keypoints becoming their score-weighted mean; its score
/// stays its own. Output is in descending score order.
pub fn weighted_nms(mut detections: Vec<Detection>, iou_threshold: f32) -> Vec<Detection> {
    // Stable sort, like std::stable_sort over (index, score) pairs.
    detections.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut remaining: Vec<usize> = (0..detections.len()).collect();
    let mut out = Vec::new();
    while let Some(&first) = remaining.first() {
        let top = &detections[first];
        let (candidates, rest): (Vec<usize>, Vec<usize>) = remaining
            .iter()
            .partition(|&&i| iou(&detections[i], top) > iou_threshold);
        let mut merged = top.clone();
        if !candidates.is_empty() {
            let (mut xmin, mut ymin, mut xmax, mut ymax, mut total) = (0.0, 0.0, 0.0, 0.0, 0.0);
            let mut keypoints = vec![[0.0f32; 2]; top.keypoints.len()];
            for &i in &candidates {
                let d = &detections[i];
                total += d.score;
                xmin += d.xmin * d.score;
                ymin += d.ymin * d.score;
                xmax += (d.xmin + d.width) * d.score;
                ymax += (d.ymin + d.height) * d.score;
                for (acc, kp) in keypoints.iter_mut().zip(&d.keypoints) {
                    acc[0] += kp[0] * d.score;
                    acc[1] += kp[1] * d.score;
                }
            }
            merged.xmin = xmin / total;
            merged.ymin = ymin / total;
            merged.width = xmax / total - merged.xmin;
            merged.height = ymax / total - merged.ymin;
            merged.keypoints = keypoints
                .into_iter()
                .map(|[x, y]| [x / total, y / total])
                .collect();
        }
        out.push(merged);
        if rest.len() == remaining.len() {
            break;
        }
        remaining = rest;
    }
    out
}

/// Maps a detection from the letterboxed tensor back onto the unpadded image.
pub fn remove_letterbox(d: &mut Detection, pad: &Padding) {
    let sx = 1.0 - pad.left - pad.right;
    let sy = 1.0 - pad.top - pad.bottom;
    d.xmin = (d.xmin - pad.left) / sx;
    d.ymin = (d.ymin - pad.top) / sy;
    d.width /= sx;
    d.height /= sy;
    for kp in &mut d.keypoints {
        kp[0] = (kp[0] - pad.left) / sx;
        kp[1] = (kp[1] - pad.top) / sy;
    }
}

/// What sets one of MediaPipe's SSD detectors (BlazePose's, the palm's) apart from the
/// other; the rest of their graph options are the same: anchor scales 0.1484375–0.75 at
/// cell centres, one fixed-size square anchor per aspect, boxes then `num_keypoints`
/// (x, y) pairs, scores clipped at ±100, weighted NMS at IoU 0.3.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SsdSpec {
    /// The square input's side.
    pub input_size: usize,
    /// `SsdAnchorsCalculatorOptions.strides`.
    pub strides: &'static [u32],
    /// Keypoints per detection.
    pub num_keypoints: usize,
    /// The input tensor's value range.
    pub range: ValueRange,
    /// How many anchors the options generate (checked in debug builds and tests).
    pub anchors: usize,
}

impl SsdSpec {
    /// The anchor options of this detector's graph.
    pub fn anchor_options(&self) -> AnchorOptions {
        AnchorOptions {
            input_width: self.input_size as u32,
            input_height: self.input_size as u32,
            min_scale: 0.1484375,
            max_scale: 0.75,
            anchor_offset_x: 0.5,
            anchor_offset_y: 0.5,
            strides: self.strides.to_vec(),
            aspect_ratios: vec![1.0],
            interpolated_scale_aspect_ratio: 1.0,
            fixed_anchor_size: true,
        }
    }

    /// The decode options; `min_score` is `min_detection_confidence`.
    pub fn decode_options(&self, min_score: f32) -> DecodeOptions {
        DecodeOptions {
            num_coords: 4 + 2 * self.num_keypoints,
            box_coord_offset: 0,
            keypoint_coord_offset: 4,
            num_keypoints: self.num_keypoints,
            num_values_per_keypoint: 2,
            scale: self.input_size as f32,
            score_clipping_thresh: 100.0,
            min_score,
        }
    }
}

/// Both MediaPipe detectors suppress at this IoU.
const MEDIAPIPE_NMS_IOU: f32 = 0.3;

/// An SSD detector on the whole frame, as MediaPipe's body and palm detectors both are:
/// the frame letterboxed (black bars) onto the square input, anchors decoded, weighted
/// NMS, letterbox removed.
pub struct SsdDetector {
    /// The square input's side.
    input_size: usize,
    anchors: Vec<Anchor>,
    decode: DecodeOptions,
    range: ValueRange,
    nms_iou: f32,
}

impl SsdDetector {
    pub fn new(
        anchors: &AnchorOptions,
        decode: DecodeOptions,
        range: ValueRange,
        nms_iou: f32,
    ) -> Self {
        Self {
            input_size: anchors.input_width as usize,
            anchors: anchors::generate(anchors),
            decode,
            range,
            nms_iou,
        }
    }

    /// One of MediaPipe's detectors; `min_score` is `min_detection_confidence` (Python
    /// default 0.5).
    pub fn mediapipe(spec: &SsdSpec, min_score: f32) -> Self {
        let detector = Self::new(
            &spec.anchor_options(),
            spec.decode_options(min_score),
            spec.range,
            MEDIAPIPE_NMS_IOU,
        );
        debug_assert_eq!(detector.anchor_count(), spec.anchors);
        detector
    }

    /// The anchors generated.
    pub fn anchor_count(&self) -> usize {
        self.anchors.len()
    }

    /// The whole frame letterboxed onto the square input in the model's value range; the
    /// bars are zero in pixel space.
    pub fn preprocess(&self, image: &RgbImage) -> (Vec<f32>, Padding) {
        roi_to_tensor(
            image,
            &NormRect::FULL_IMAGE,
            self.input_size,
            Border::Zero,
            self.range,
        )
    }

    /// Decoded, suppressed detections in image-normalised coordinates, best first.
    pub fn postprocess(&self, boxes: &[f32], scores: &[f32], padding: &Padding) -> Vec<Detection> {
        let decoded = decode(boxes, scores, &self.anchors, &self.decode);
        let mut kept = weighted_nms(decoded, self.nms_iou);
        for d in &mut kept {
            remove_letterbox(d, padding);
        }
        kept
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(score: f32, x: f32) -> Detection {
        Detection {
            score,
            xmin: x,
            ymin: 0.0,
            width: 1.0,
            height: 1.0,
            keypoints: vec![[x, 0.0]],
        }
    }

    #[test]
    fn weighted_nms_merges_overlaps_and_keeps_top_score() {
        let out = weighted_nms(vec![det(0.6, 0.1), det(0.9, 0.0), det(0.7, 5.0)], 0.3);
        assert_eq!(out.len(), 2);
        assert_eq!(out[0].score, 0.9);
        let expect = (0.9 * 0.0 + 0.6 * 0.1) / 1.5;
        assert!((out[0].xmin - expect).abs() < 1e-6);
        assert!((out[0].keypoints[0][0] - expect).abs() < 1e-6);
        assert_eq!(out[1].xmin, 5.0);
    }

    #[test]
    fn decode_applies_anchor_scale_and_threshold() {
        let anchors = [Anchor {
            x_center: 0.5,
            y_center: 0.5,
            width: 1.0,
            height: 1.0,
        }; 2];
        let o = DecodeOptions {
            num_coords: 6,
            box_coord_offset: 0,
            keypoint_coord_offset: 4,
            num_keypoints: 1,
            num_values_per_keypoint: 2,
            scale: 100.0,
            score_clipping_thresh: 100.0,
            min_score: 0.5,
        };
        let boxes = [
            10.0, -10.0, 20.0, 40.0, 5.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        ];
        let out = decode(&boxes, &[3.0, f32::NAN], &anchors, &o);
        assert_eq!(out.len(), 1, "NaN score is dropped");
        let d = &out[0];
        assert!((d.xmin - 0.5).abs() < 1e-6 && (d.ymin - 0.2).abs() < 1e-6);
        assert!((d.width - 0.2).abs() < 1e-6 && (d.height - 0.4).abs() < 1e-6);
        assert_eq!(d.keypoints[0], [0.55, 0.55]);
    }

    #[test]
    fn letterbox_removal_inverts_padding() {
        let mut d = det(1.0, 0.25);
        d.keypoints[0] = [0.5, 0.25];
        remove_letterbox(
            &mut d,
            &Padding {
                left: 0.0,
                top: 0.25,
                right: 0.0,
                bottom: 0.25,
            },
        );
        assert_eq!(d.keypoints[0], [0.5, 0.0]);
        assert_eq!(d.height, 2.0);
    }
}
