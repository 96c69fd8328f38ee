//! The two BlazePose models for one frame: the shared detector → ROI → landmarks core
//! ([`crate::roi`]) with BlazePose's ROI rule and decode, and tracking for streams.

use std::sync::Arc;
use std::time::Instant;

use crate::roi::{LandmarkModel, PipelineError, RoiPipeline, RoiTimings, Run};
use crate::vision::image::RgbImage;
use crate::vision::rect::NormRect;

use super::detector::{alignment_roi, detection_to_roi};
use super::landmarks::{self, PoseLandmarks, RawLandmarks};

/// Detector outputs, in the order the batcher returns them.
pub const DETECTOR_OUTPUTS: &[&str] = &["boxes", "scores"];
/// Landmark-model outputs read, in order; segmentation is never computed.
pub const LANDMARK_OUTPUTS: &[&str] = &["landmarks", "pose_flag", "heatmap", "world_landmarks"];

/// BlazePose's part of the pipeline: the ROI from the detector's hip and scale keypoints,
/// the landmark model's four outputs.
pub static BLAZEPOSE: LandmarkModel<PoseLandmarks> = LandmarkModel::new(
    ["detector", "landmarks"],
    LANDMARK_OUTPUTS,
    detection_to_roi,
    landmarks::preprocess,
    decode,
);

fn decode(run: &Run) -> Option<PoseLandmarks> {
    let [lms, _, heat, world] = run.outputs.as_slice() else {
        return None;
    };
    let raw = RawLandmarks {
        landmarks: lms,
        flag: run.flag,
        heatmap: heat,
        world,
    };
    landmarks::decode(&raw, &run.roi, &run.padding, run.min_presence)
}

/// The detector and landmark models behind their batchers.
pub type PosePipeline = RoiPipeline<PoseLandmarks>;

impl RoiPipeline<PoseLandmarks> {
    /// One person in a stream: the landmark model runs on `tracked` (the ROI from the
    /// previous frame's landmarks) and the detector only when there is none or the person
    /// was lost in it. Returns whether the ROI was tracked.
    pub async fn estimate_tracked(
        &self,
        image: Arc<RgbImage>,
        tracked: Option<NormRect>,
        deadline: Instant,
    ) -> Result<(Option<PoseLandmarks>, RoiTimings, bool), PipelineError> {
        let mut timings = RoiTimings::default();
        if let Some(roi) = tracked {
            let mut found = self
                .in_rois(image.clone(), vec![roi], deadline, &mut timings)
                .await?;
            if !found.is_empty() {
                return Ok((Some(found.remove(0)), timings, true));
            }
        }
        let rois = self.detect(&image, deadline, &mut timings).await?;
        let mut found = self
            .in_rois(
                image,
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
}
