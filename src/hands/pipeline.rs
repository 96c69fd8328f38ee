//! Runs the palm detector and the hand landmark model through their batchers.

use std::sync::Arc;
use std::time::{Duration, Instant};

use super::detector::{palm_to_roi, PalmDetector};
use super::landmarks::{self, HandLandmarks};
use crate::batch::{BatchError, Batcher};
use crate::pose::pipeline::{blocking, output as take, PoseError};
use crate::vision::image::RgbImage;
use crate::vision::rect::NormRect;

/// Palm detector outputs, in the order the batcher returns them.
pub const PALM_OUTPUTS: &[&str] = &["boxes", "scores"];
/// Hand landmark outputs read, in order.
pub const HAND_OUTPUTS: &[&str] = &["landmarks", "hand_flag", "handedness", "world_landmarks"];

/// Why a frame got no hands.
#[derive(Debug, thiserror::Error)]
pub enum HandError {
    #[error(transparent)]
    Batch(#[from] BatchError),
    #[error("hand model output malformed: {0}")]
    Output(String),
}

// The pre-processing and output helpers are shared with the pose pipeline.
impl From<PoseError> for HandError {
    fn from(e: PoseError) -> Self {
        match e {
            PoseError::Batch(b) => HandError::Batch(b),
            PoseError::Output(message) => HandError::Output(message),
        }
    }
}

/// Thresholds (MediaPipe's Python names).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandOptions {
    pub min_detection_confidence: f32,
    /// The hand flag threshold (`min_tracking_confidence`).
    pub min_presence_confidence: f32,
    pub max_hands: usize,
}

/// Time per stage for one frame's hands.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HandTimings {
    pub detect: Duration,
    pub landmarks: Duration,
    pub queue: Duration,
}

pub struct HandPipeline {
    detector: Arc<PalmDetector>,
    detect: Batcher,
    landmarks: Batcher,
    options: HandOptions,
}

impl HandPipeline {
    pub fn new(detect: Batcher, landmarks: Batcher, options: HandOptions) -> Self {
        Self {
            detector: Arc::new(PalmDetector::new(options.min_detection_confidence)),
            detect,
            landmarks,
            options,
        }
    }

    pub fn batchers(&self) -> [&Batcher; 2] {
        [&self.detect, &self.landmarks]
    }

    /// Hands found by the palm detector (at most `max_hands`), best first.
    pub async fn estimate(
        &self,
        image: Arc<RgbImage>,
        deadline: Instant,
    ) -> Result<(Vec<HandLandmarks>, HandTimings), HandError> {
        let mut t = HandTimings::default();
        let started = Instant::now();
        let (detector, img) = (self.detector.clone(), image.clone());
        let (tensor, padding) = blocking(move || detector.preprocess(&img)).await?;
        let mut item = self.detect.infer(tensor, deadline).await?;
        t.queue += item.queue_wait;
        let (boxes, scores) = (take(&mut item, 0, "palm")?, take(&mut item, 1, "palm")?);
        let palms = self.detector.postprocess(&boxes, &scores, &padding);
        t.detect = started.elapsed().saturating_sub(item.queue_wait);
        let rois = palms
            .iter()
            .take(self.options.max_hands)
            .map(|d| palm_to_roi(d, image.width, image.height))
            .collect();
        let hands = self.in_rois(image, rois, deadline, &mut t).await?;
        Ok((hands, t))
    }

    /// Hands in given ROIs (from the body's wrists, or tracked from the last frame): the
    /// palm detector is skipped. ROIs where the hand flag is below threshold yield nothing.
    pub async fn in_rois(
        &self,
        image: Arc<RgbImage>,
        rois: Vec<NormRect>,
        deadline: Instant,
        t: &mut HandTimings,
    ) -> Result<Vec<HandLandmarks>, HandError> {
        let started = Instant::now();
        let min_presence = self.options.min_presence_confidence;
        let runs = rois.into_iter().map(|roi| {
            let img = image.clone();
            async move {
                let (tensor, padding) = blocking(move || landmarks::preprocess(&img, &roi)).await?;
                let mut item = self.landmarks.infer(tensor, deadline).await?;
                let lms = take(&mut item, 0, "hand")?;
                let flag = take(&mut item, 1, "hand")?.first().copied().unwrap_or(0.0);
                let side = take(&mut item, 2, "hand")?
                    .first()
                    .copied()
                    .unwrap_or(f32::NAN);
                let world = take(&mut item, 3, "hand")?;
                let hand =
                    landmarks::decode(&lms, flag, side, &world, &roi, &padding, min_presence);
                Ok::<_, HandError>((hand, item.queue_wait))
            }
        });
        let mut hands = Vec::new();
        let mut queued = Duration::ZERO;
        for r in futures::future::join_all(runs).await {
            let (hand, wait) = r?;
            queued = queued.max(wait);
            hands.extend(hand);
        }
        t.queue += queued;
        t.landmarks += started.elapsed().saturating_sub(queued);
        Ok(hands)
    }
}
