//! Runs the two BlazePose models through their batchers for one frame.

use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::batch::{BatchError, Batcher, ItemResult};
use crate::vision::image::RgbImage;

use super::detector::{alignment_roi, detection_to_roi, PoseDetector};
use super::landmarks::{self, PoseLandmarks, RawLandmarks};
use crate::vision::rect::NormRect;

/// Detector outputs, in the order the batcher returns them.
pub const DETECTOR_OUTPUTS: &[&str] = &["boxes", "scores"];
/// Landmark-model outputs read, in order; segmentation is never computed.
pub const LANDMARK_OUTPUTS: &[&str] = &["landmarks", "pose_flag", "heatmap", "world_landmarks"];

/// Thresholds of the pipeline (MediaPipe's Python API names in the comments).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseOptions {
    /// `min_detection_confidence`.
    pub min_detection_confidence: f32,
    /// `min_tracking_confidence`: the pose-flag threshold.
    pub min_presence_confidence: f32,
    /// People reported per frame, best detections first.
    pub max_people: usize,
}

/// Time spent per stage for one frame (compute includes pre/post-processing).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PoseTimings {
    pub detect: Duration,
    pub landmarks: Duration,
    /// Time the frame's items spent queued for a model, summed over stages.
    pub queue: Duration,
}

/// Why a frame got no pose result.
#[derive(Debug, thiserror::Error)]
pub enum PoseError {
    #[error(transparent)]
    Batch(#[from] BatchError),
    #[error("model output malformed: {0}")]
    Output(String),
}

/// The detector and landmark models behind their batchers.
pub struct PosePipeline {
    detector: Arc<PoseDetector>,
    detect: Batcher,
    landmarks: Batcher,
    options: PoseOptions,
}

/// Runs CPU work on tokio's blocking pool.
pub(crate) async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> T + Send + 'static,
) -> Result<T, PoseError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| PoseError::Output(format!("pre-processing task failed: {e}")))
}

/// Takes output `i` out of `item` (no copy).
pub(crate) fn output(item: &mut ItemResult, i: usize, model: &str) -> Result<Vec<f32>, PoseError> {
    item.outputs
        .get_mut(i)
        .map(std::mem::take)
        .ok_or_else(|| PoseError::Output(format!("{model}: output {i} missing")))
}

impl PosePipeline {
    pub fn new(detect: Batcher, landmarks: Batcher, options: PoseOptions) -> Self {
        Self {
            detector: Arc::new(PoseDetector::new(options.min_detection_confidence)),
            detect,
            landmarks,
            options,
        }
    }

    /// The batchers, detector first.
    pub fn batchers(&self) -> [&Batcher; 2] {
        [&self.detect, &self.landmarks]
    }

    /// Every person found in `image` (at most `max_people`), best first; none is not an error.
    pub async fn estimate(
        &self,
        image: Arc<RgbImage>,
        deadline: Instant,
    ) -> Result<(Vec<PoseLandmarks>, PoseTimings), PoseError> {
        let mut timings = PoseTimings::default();
        let rois = self.detect(&image, deadline, &mut timings).await?;
        let people = self.landmarks(&image, rois, deadline, &mut timings).await?;
        Ok((people, timings))
    }

    /// One person in a stream: the landmark model runs on `tracked` (the ROI from the
    /// previous frame's landmarks) and the detector only when there is none or the person
    /// was lost in it. Returns whether the ROI was tracked.
    pub async fn estimate_tracked(
        &self,
        image: Arc<RgbImage>,
        tracked: Option<NormRect>,
        deadline: Instant,
    ) -> Result<(Option<PoseLandmarks>, PoseTimings, bool), PoseError> {
        let mut timings = PoseTimings::default();
        if let Some(roi) = tracked {
            let mut found = self
                .landmarks(&image, vec![roi], deadline, &mut timings)
                .await?;
            if !found.is_empty() {
                return Ok((Some(found.remove(0)), timings, true));
            }
        }
        let rois = self.detect(&image, deadline, &mut timings).await?;
        let mut found = self
            .landmarks(
                &image,
                rois.into_iter().take(1).collect(),
                deadline,
                &mut timings,
            )
            .await?;
        let person = (!found.is_empty()).then(|| found.remove(0));
        Ok((person, timings, false))
    }

    /// The next frame's ROI from a person's auxiliary landmarks.
    pub fn next_roi(person: &PoseLandmarks, width: u32, height: u32) -> Option<NormRect> {
        let [c, s] = [person.auxiliary.first()?, person.auxiliary.get(1)?];
        Some(alignment_roi([c.x, c.y], [s.x, s.y], width, height))
    }

    /// The detector's ROIs, best first, at most `max_people`.
    async fn detect(
        &self,
        image: &Arc<RgbImage>,
        deadline: Instant,
        timings: &mut PoseTimings,
    ) -> Result<Vec<NormRect>, PoseError> {
        let started = Instant::now();
        let (detector, img) = (self.detector.clone(), image.clone());
        let (tensor, padding) = blocking(move || detector.preprocess(&img)).await?;
        let mut item = self.detect.infer(tensor, deadline).await?;
        timings.queue += item.queue_wait;
        let (boxes, scores) = (
            output(&mut item, 0, "detector")?,
            output(&mut item, 1, "detector")?,
        );
        let detections = self.detector.postprocess(&boxes, &scores, &padding);
        timings.detect += started.elapsed().saturating_sub(item.queue_wait);
        Ok(detections
            .iter()
            .take(self.options.max_people)
            .map(|d| detection_to_roi(d, image.width, image.height))
            .collect())
    }

    /// Landmarks in each ROI; ROIs where the pose flag is below threshold yield nobody.
    async fn landmarks(
        &self,
        image: &Arc<RgbImage>,
        rois: Vec<NormRect>,
        deadline: Instant,
        timings: &mut PoseTimings,
    ) -> Result<Vec<PoseLandmarks>, PoseError> {
        let started = Instant::now();
        let runs = rois.into_iter().map(|roi| {
            let img = image.clone();
            async move {
                let (tensor, padding) = blocking(move || landmarks::preprocess(&img, &roi)).await?;
                let mut item = self.landmarks.infer(tensor, deadline).await?;
                let (lms, flag, heat, world) = (
                    output(&mut item, 0, "landmarks")?,
                    output(&mut item, 1, "landmarks")?,
                    output(&mut item, 2, "landmarks")?,
                    output(&mut item, 3, "landmarks")?,
                );
                let raw = RawLandmarks {
                    landmarks: &lms,
                    flag: flag.first().copied().unwrap_or(0.0),
                    heatmap: &heat,
                    world: &world,
                };
                Ok::<_, PoseError>((
                    landmarks::decode(&raw, &roi, &padding, self.options.min_presence_confidence),
                    item.queue_wait,
                ))
            }
        });
        let mut people = Vec::new();
        let mut queued = Duration::ZERO;
        for result in futures::future::join_all(runs).await {
            let (person, wait) = result?;
            queued = queued.max(wait);
            people.extend(person);
        }
        timings.queue += queued;
        timings.landmarks += started.elapsed().saturating_sub(queued);
        Ok(people)
    }
}
