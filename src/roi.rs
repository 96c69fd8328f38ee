//! The detector → ROI → landmark-model core that MediaPipe's body and hand pipelines share
//! ([`crate::pose::pipeline`], [`crate::hands::pipeline`]): an SSD detector on the whole
//! frame, one ROI per detection, the landmark model on each ROI, both models behind their
//! batchers. The models differ only in their ROI rule and their landmark decode
//! ([`LandmarkModel`], a table of functions); the stage order, timing and output handling are written once here.

use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::batch::{BatchError, Batcher, ItemResult};
use crate::vision::detection::{Detection, SsdDetector};
use crate::vision::image::RgbImage;
use crate::vision::rect::{NormRect, Padding};

/// Why a frame got no landmarks from a pipeline.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The batcher refused or failed the item (queue full, deadline, runtime error).
    #[error(transparent)]
    Batch(#[from] BatchError),
    /// A model returned fewer outputs than its pipeline reads, or pre-processing died.
    #[error("model output malformed: {0}")]
    Output(String),
}

/// Thresholds of a pipeline (MediaPipe's Python API names).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RoiOptions {
    /// `min_detection_confidence`.
    pub min_detection_confidence: f32,
    /// `min_tracking_confidence`: the landmark model's presence-flag threshold.
    pub min_presence_confidence: f32,
    /// Detections taken per frame, best first (people, or hands).
    pub max_found: usize,
}

/// Time spent per stage for one frame (compute includes pre/post-processing).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RoiTimings {
    /// The detector, its queue wait excluded.
    pub detect: Duration,
    /// The landmark model over every ROI (they run concurrently), queue wait excluded.
    pub landmarks: Duration,
    /// Time the frame's items spent queued for a model, summed over stages.
    pub queue: Duration,
}

/// One landmark-model run, for its model's decode.
pub struct Run {
    /// The outputs the model reads, in its order, taken out of the batch item.
    pub outputs: Vec<Vec<f32>>,
    /// The landmark model's presence flag (output 1 in both models; 0 if empty).
    pub flag: f32,
    /// The ROI the model ran on, and the padding its crop added.
    pub roi: NormRect,
    pub padding: Padding,
    /// `min_tracking_confidence`: below it, the run found nothing.
    pub min_presence: f32,
}

/// What one MediaPipe landmark model adds to the shared core: its ROI rule, its input and
/// its decode.
pub struct LandmarkModel<T> {
    /// The detector's name in error messages.
    detector: &'static str,
    /// The landmark model's name in error messages.
    landmarks: &'static str,
    /// How many outputs its decode reads.
    outputs: usize,
    /// The landmark ROI of a detection in a `width` × `height` frame.
    roi: fn(&Detection, u32, u32) -> NormRect,
    /// The landmark model's input tensor for a ROI, and the padding it added.
    preprocess: fn(&RgbImage, &NormRect) -> (Vec<f32>, Padding),
    /// One run's result: `None` when the flag is below `min_presence` or the outputs are
    /// not the expected size.
    decode: fn(&Run) -> Option<T>,
}

impl<T> LandmarkModel<T> {
    /// A model whose landmark stage reads `outputs` (names, in the batcher's order).
    pub const fn new(
        names: [&'static str; 2],
        outputs: &'static [&'static str],
        roi: fn(&Detection, u32, u32) -> NormRect,
        preprocess: fn(&RgbImage, &NormRect) -> (Vec<f32>, Padding),
        decode: fn(&Run) -> Option<T>,
    ) -> Self {
        Self {
            detector: names[0],
            landmarks: names[1],
            outputs: outputs.len(),
            roi,
            preprocess,
            decode,
        }
    }
}

/// A detector and a landmark model behind their batchers.
pub struct RoiPipeline<T: 'static> {
    model: &'static LandmarkModel<T>,
    detector: Arc<SsdDetector>,
    detect: Batcher,
    landmarks: Batcher,
    options: RoiOptions,
}

/// Runs CPU work on tokio's blocking pool.
pub(crate) async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> T + Send + 'static,
) -> Result<T, PipelineError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| PipelineError::Output(format!("pre-processing task failed: {e}")))
}

/// Takes output `i` out of `item` (no copy).
fn output(item: &mut ItemResult, i: usize, model: &str) -> Result<Vec<f32>, PipelineError> {
    item.outputs
        .get_mut(i)
        .map(std::mem::take)
        .ok_or_else(|| PipelineError::Output(format!("{model}: output {i} missing")))
}

impl<T: Send + 'static> RoiPipeline<T> {
    /// `detector` decodes the `detect` batcher's outputs (boxes, scores); `model` reads
    /// the `landmarks` batcher's.
    pub fn new(
        model: &'static LandmarkModel<T>,
        detector: SsdDetector,
        detect: Batcher,
        landmarks: Batcher,
        options: RoiOptions,
    ) -> Self {
        Self {
            model,
            detector: Arc::new(detector),
            detect,
            landmarks,
            options,
        }
    }

    /// The batchers, detector first.
    pub fn batchers(&self) -> [&Batcher; 2] {
        [&self.detect, &self.landmarks]
    }

    /// Everything found in `image` (at most `max_found`), best first; none is not an error.
    pub async fn estimate(
        &self,
        image: Arc<RgbImage>,
        deadline: Instant,
    ) -> Result<(Vec<T>, RoiTimings), PipelineError> {
        let mut timings = RoiTimings::default();
        let rois = self.detect(&image, deadline, &mut timings).await?;
        let found = self.in_rois(image, rois, deadline, &mut timings).await?;
        Ok((found, timings))
    }

    /// The detector's ROIs, best first, at most `max_found`.
    pub async fn detect(
        &self,
        image: &Arc<RgbImage>,
        deadline: Instant,
        timings: &mut RoiTimings,
    ) -> Result<Vec<NormRect>, PipelineError> {
        let started = Instant::now();
        let (detector, img) = (self.detector.clone(), image.clone());
        let (tensor, padding) = blocking(move || detector.preprocess(&img)).await?;
        let mut item = self.detect.infer(tensor, deadline).await?;
        timings.queue += item.queue_wait;
        let (boxes, scores) = (
            output(&mut item, 0, self.model.detector)?,
            output(&mut item, 1, self.model.detector)?,
        );
        let detections = self.detector.postprocess(&boxes, &scores, &padding);
        timings.detect += started.elapsed().saturating_sub(item.queue_wait);
        Ok(detections
            .iter()
            .take(self.options.max_found)
            .map(|d| (self.model.roi)(d, image.width, image.height))
            .collect())
    }

    /// The landmark model in each ROI (concurrently, so they can share a batch); ROIs
    /// where the presence flag is below threshold yield nothing. The detector is not run:
    /// the ROIs may come from it, from the last frame (tracking) or from another model.
    pub async fn in_rois(
        &self,
        image: Arc<RgbImage>,
        rois: Vec<NormRect>,
        deadline: Instant,
        timings: &mut RoiTimings,
    ) -> Result<Vec<T>, PipelineError> {
        let started = Instant::now();
        let min_presence = self.options.min_presence_confidence;
        let model = self.model;
        let runs = rois.into_iter().map(|roi| {
            let img = image.clone();
            async move {
                let (tensor, padding) = blocking(move || (model.preprocess)(&img, &roi)).await?;
                let mut item = self.landmarks.infer(tensor, deadline).await?;
                let outputs = (0..model.outputs)
                    .map(|i| output(&mut item, i, model.landmarks))
                    .collect::<Result<Vec<_>, _>>()?;
                let run = Run {
                    flag: outputs
                        .get(1)
                        .and_then(|f| f.first())
                        .copied()
                        .unwrap_or(0.0),
                    outputs,
                    roi,
                    padding,
                    min_presence,
                };
                Ok::<_, PipelineError>(((model.decode)(&run), item.queue_wait))
            }
        });
        let mut found = Vec::new();
        // The runs wait side by side: the frame waited as long as the longest wait.
        let mut queued = Duration::ZERO;
        for result in futures::future::join_all(runs).await {
            let (one, wait) = result?;
            queued = queued.max(wait);
            found.extend(one);
        }
        timings.queue += queued;
        timings.landmarks += started.elapsed().saturating_sub(queued);
        Ok(found)
    }
}
