//! The hands path: hands placed from the body's wrists (the palm detector skipped) or
//! found by the palm detector, and a governed command for a robot hand.

use std::sync::Arc;
use std::time::Instant;

use serde::Serialize;

use super::keypoints::{world_keypoints, WorldKeypoint};
use super::{Engine, EngineError};
use crate::hands::detector::{landmarks_to_roi, pose_to_roi};
use crate::hands::landmarks::{HandLandmarks, Handedness};
use crate::hands::pipeline::HandTimings;
use crate::pose::landmarks::PoseLandmarks;
use crate::pose::topology::Side;
use crate::robot::hand::{hand_command, HandMode, RobotHand};
use crate::robot::retarget::Command;
use crate::safety::governor::JointState;
use crate::vision::image::RgbImage;
use crate::vision::rect::NormRect;

/// A hand keypoint: x, y in pixels, z on the scale of x (relative to the wrist).
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct HandKeypoint {
    pub name: &'static str,
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

/// Where a hand's region came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum HandSource {
    /// The body's wrist, index and pinky: the palm detector was skipped.
    Pose,
    PalmDetector,
    /// The region tracked from the previous frame's landmarks (teleop streams).
    Tracked,
}

/// One hand.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Hand {
    /// MediaPipe's label, which assumes a mirrored image: on a plain camera image `left`
    /// is the person's right hand.
    #[schema(value_type = String)]
    pub handedness: Handedness,
    pub handedness_score: f32,
    /// The hand flag.
    pub score: f32,
    pub source: HandSource,
    pub roi: NormRect,
    pub keypoints: Vec<HandKeypoint>,
    /// Metres, origin near the hand's centre.
    pub world_keypoints: Vec<WorldKeypoint>,
    /// The governed command for the configured robot hand, when one was asked for.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub command: Option<Command>,
}

/// A robot-hand command request.
#[derive(Clone, Copy, Debug)]
pub struct HandSpec<'a> {
    pub robot: &'a str,
    pub mode: HandMode,
    /// The person's hand that drives it.
    pub side: Side,
    /// The previous hand command and the time since it, for the governor.
    pub previous: Option<&'a JointState>,
    pub dt: Option<f64>,
}

impl Engine {
    /// A robot hand by name, or `UnknownRobot`.
    pub fn robot_hand(&self, name: &str) -> Result<&RobotHand, EngineError> {
        self.robot_hands
            .get(name)
            .ok_or_else(|| EngineError::UnknownRobot {
                name: name.to_string(),
            })
    }

    /// Commands the robot hand from the person's chosen hand among `found` (MediaPipe
    /// labels assume a mirrored image, so the person's right hand is labelled `Left`),
    /// reporting it on the same hand of `hands` (index-aligned with `found`); with no such
    /// hand the robot hand holds, reported on no hand.
    pub(super) fn command_hand(
        &self,
        spec: &HandSpec,
        found: &[HandLandmarks],
        hands: &mut [Hand],
    ) -> Result<(), EngineError> {
        let robot = self.robot_hand(spec.robot)?;
        let label = Handedness::of(spec.side);
        let mut governor = robot.resume(spec.previous).map_err(|e| {
            crate::request::InvalidInput::new(format!("hand_previous.{}", e.field()), e.to_string())
        })?;
        let chosen = found.iter().zip(hands.iter_mut());
        if let Some((seen, hand)) = chosen.into_iter().find(|(h, _)| h.handedness == label) {
            let command = hand_command(
                robot,
                spec.mode,
                &seen.world,
                seen.score,
                spec.side,
                &mut governor,
                spec.dt,
            );
            self.count_interventions(&command);
            hand.command = Some(command);
        }
        Ok(())
    }

    /// Hands in given ROIs (the palm detector skipped): from a body's wrists, or tracked.
    pub async fn hands_in(
        &self,
        image: Arc<RgbImage>,
        rois: Vec<NormRect>,
        deadline: Instant,
    ) -> Result<Vec<HandLandmarks>, EngineError> {
        let mut t = HandTimings::default();
        Ok(self.hands.in_rois(image, rois, deadline, &mut t).await?)
    }

    /// Hands in ROIs placed from a body: one landmark run in each, then a second in the
    /// ROI its landmarks give (`landmarks_to_roi`), which re-centres and re-sizes the crop
    /// on the hand as MediaPipe's tracking does (Holistic uses a recrop model for this
    /// step, which the 0.10.14 wheel's hand models do not include).
    pub async fn hands_from_body(
        &self,
        image: Arc<RgbImage>,
        rois: Vec<NormRect>,
        deadline: Instant,
    ) -> Result<Vec<HandLandmarks>, EngineError> {
        let first = self.hands_in(image.clone(), rois, deadline).await?;
        let refined: Vec<NormRect> = first
            .iter()
            .filter_map(|h| landmarks_to_roi(&h.landmarks, image.width, image.height))
            .collect();
        if refined.len() != first.len() {
            return Ok(first);
        }
        self.hands_in(image, refined, deadline).await
    }

    /// Hands in a frame, normalised: from the first person's wrists when there is one
    /// (the palm detector skipped), else (or when that finds none) from the palm detector.
    pub async fn locate_hands(
        &self,
        image: &Arc<RgbImage>,
        person: Option<&PoseLandmarks>,
        deadline: Instant,
    ) -> Result<(Vec<HandLandmarks>, HandSource), EngineError> {
        // Wrist, pinky, index per side; MediaPipe Holistic needs the wrist's visibility > 0.1.
        let rois: Vec<NormRect> = person
            .map(|p| {
                Side::BOTH
                    .map(Side::hand)
                    .into_iter()
                    .filter(|&[w, _, _]| p.landmarks[w].visibility > 0.1)
                    .map(|[w, pk, ix]| {
                        let xy = |i: usize| [p.landmarks[i].x, p.landmarks[i].y];
                        pose_to_roi(xy(w), xy(pk), xy(ix), image.width, image.height)
                    })
                    .collect()
            })
            .unwrap_or_default();
        if !rois.is_empty() {
            let found = self.hands_from_body(image.clone(), rois, deadline).await?;
            if !found.is_empty() {
                return Ok((found, HandSource::Pose));
            }
        }
        let found = self.hands.estimate(image.clone(), deadline).await?.0;
        Ok((found, HandSource::PalmDetector))
    }
}

/// A hand as reported (`source`: where its region came from): landmarks scaled from normalised coordinates to pixels, and named.
pub fn hand(hand: &HandLandmarks, source: HandSource, width: u32, height: u32) -> Hand {
    let (w, h) = (width as f32, height as f32);
    Hand {
        handedness: hand.handedness,
        handedness_score: hand.handedness_score,
        score: hand.score,
        source,
        roi: hand.roi,
        keypoints: hand
            .landmarks
            .iter()
            .zip(crate::hands::topology::NAMES)
            .map(|(p, name)| HandKeypoint {
                name,
                x: p[0] * w,
                y: p[1] * h,
                z: p[2] * w,
            })
            .collect(),
        world_keypoints: world_keypoints(&hand.world, &crate::hands::topology::NAMES),
        command: None,
    }
}
