//! Perception: one input → the person's filled arm joints (and the operator's hand), the
//! heavy part of a step (decode, landmarks on the tracked ROI, One-Euro, IK fill), run
//! while the session's schedule keeps sending commands. What it keeps between inputs
//! ([`Tracking`]) belongs to the robot and survives reconnects.

use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::engine::{Engine, EngineError, StreamSlot};
use crate::ik::bones::ArmBones;
use crate::ik::fill::{Frame, Joint, Observed};
use crate::ik::history::ArmHistory;
use crate::ik::sides::{mark, SideTracker};
use crate::ik::Point;
use crate::pose::landmarks::PoseLandmarks;
use crate::pose::pipeline::PosePipeline;
use crate::pose::topology::Side;
use crate::request::KeypointsRequest;
use crate::robot::registry::Robot;
use crate::vision::image::RgbImage;
use crate::vision::rect::NormRect;

use super::filter::OneEuro;
use super::settings::SessionSettings;
use super::types::{SessionEvent, SessionInput, StepLatency, View};

/// What perception keeps between inputs: the tracked ROIs, filters, calibrated bones and
/// arm histories, the previous frame's joints (for the speed check).
#[derive(Clone, Debug)]
pub struct Tracking {
    roi: Option<NormRect>,
    hand_roi: Option<NormRect>,
    filters: Vec<[OneEuro; 3]>,
    arms: [ArmHistory; 2],
    sides: SideTracker,
    started: Instant,
    previous_joints: Option<Vec<Joint>>,
    last_input: Option<Instant>,
    person_present: Option<bool>,
}

impl Default for Tracking {
    fn default() -> Self {
        Self {
            roi: None,
            hand_roi: None,
            filters: vec![Default::default(); crate::pose::topology::BODY_LANDMARKS],
            arms: [ArmHistory::new(30), ArmHistory::new(30)],
            sides: SideTracker::default(),
            started: Instant::now(),
            previous_joints: None,
            last_input: None,
            person_present: None,
        }
    }
}

/// The operator's arm in one input.
#[derive(Clone, Debug)]
pub struct Arm {
    /// World keypoints, occluded arm joints filled.
    pub joints: Vec<Joint>,
    /// The person's bones, for the bone-length check.
    pub reference: ArmBones,
}

/// The operator's hand in one frame: world landmarks (metres), hand flag, whether its ROI
/// was tracked.
#[derive(Clone, Debug)]
pub struct Hand {
    pub world: Vec<[f32; 3]>,
    pub score: f32,
    pub tracked: bool,
}

/// One perceived input.
#[derive(Clone, Debug)]
pub struct Percept {
    pub capture_us: u64,
    pub received: Instant,
    pub latency: StepLatency,
    /// The landmarks came from the tracked ROI.
    pub tracked: bool,
    pub events: Vec<SessionEvent>,
    /// `None`: nobody in view.
    pub arm: Option<Arm>,
    /// The driving arm moved at a human speed since the previous input.
    pub speed_ok: bool,
    /// With a hand robot and a frame: the hand, if seen (`Some(None)`: not seen). `None`
    /// for keypoint inputs, which say nothing about the hand.
    pub hand: Option<Option<Hand>>,
    /// What was seen, for an operator's display.
    pub view: Arc<View>,
}

/// Perception's state for one session.
pub struct Perceiver {
    engine: Arc<Engine>,
    settings: Arc<SessionSettings>,
    robot: Robot,
    pub tracking: Tracking,
    /// Counts this stream as open while it lives, which puts its frames on the engine's
    /// teleop lane while few streams are open.
    _stream: StreamSlot,
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

impl Perceiver {
    pub fn new(
        engine: Arc<Engine>,
        settings: Arc<SessionSettings>,
        robot: Robot,
        tracking: Tracking,
    ) -> Self {
        Self {
            _stream: engine.open_stream(),
            engine,
            settings,
            robot,
            tracking,
        }
    }

    /// One input → the arm (and hand) it shows. A refused input (undecodable, invalid
    /// keypoints) is an error and changes nothing.
    pub async fn perceive(
        &mut self,
        input: SessionInput,
        received: Instant,
    ) -> Result<Percept, EngineError> {
        let started = Instant::now();
        let mut latency = StepLatency {
            queued: ms(started.saturating_duration_since(received)),
            ..Default::default()
        };
        let engine = self.engine.clone();
        let deadline = started + engine.config().request_timeout();
        let capture_us = input.capture_us();
        let threshold = engine.config().ik.threshold;
        let mut events = Vec::new();
        let mut tracked = false;
        let mut seen: Option<(Arc<RgbImage>, Option<PoseLandmarks>)> = None;
        let t = &mut self.tracking;
        let frame: Option<Frame> = match input {
            SessionInput::Keypoints { keypoints, .. } => {
                let request = KeypointsRequest {
                    keypoints,
                    bones: None,
                    robot: None,
                    mode: self.settings.mode,
                    timestamp: None,
                    previous: None,
                };
                Some(request.validate()?.frame)
            }
            SessionInput::Encoded { bytes, .. } => {
                let t0 = Instant::now();
                let image = engine.decode_frame(bytes).await?;
                latency.decode = ms(t0.elapsed());
                seen = Some((Arc::new(image), None));
                None
            }
            SessionInput::Raw {
                width, height, rgb, ..
            } => {
                let t0 = Instant::now();
                let image = engine.raw_frame(width, height, rgb)?;
                latency.decode = ms(t0.elapsed());
                seen = Some((Arc::new(image), None));
                None
            }
        };
        let frame = match (frame, seen.as_mut()) {
            (Some(f), _) => Some(f),
            (None, Some((image, person_slot))) => {
                let roi = t.roi.filter(|_| !self.settings.detect_every_frame);
                let (person, timings, was_tracked) =
                    engine.track_person(image.clone(), roi, deadline).await?;
                latency.detect = ms(timings.detect);
                latency.landmarks = ms(timings.landmarks);
                tracked = was_tracked;
                t.roi = person
                    .as_ref()
                    .and_then(|p| PosePipeline::next_roi(p, image.width, image.height));
                let present = person.is_some();
                match (t.person_present, present) {
                    (Some(true), false) => events.push(SessionEvent::TrackingLost),
                    (Some(false) | None, true) => events.push(SessionEvent::TrackingFound),
                    _ => {}
                }
                t.person_present = Some(present);
                let frame = person.as_ref().map(|p| {
                    std::array::from_fn(|i| {
                        Some(Observed {
                            position: Point::from(p.world[i]),
                            visibility: p.landmarks[i].visibility,
                        })
                    })
                });
                *person_slot = person;
                frame
            }
            (None, None) => None,
        };
        // A valid input arrived (even with nobody in view: then the robot holds by
        // confidence, decelerating, like any lost joint).
        let now = Instant::now();
        let dt_input = t
            .last_input
            .map(|l| now.saturating_duration_since(l).as_secs_f64());
        t.last_input = Some(now);
        let t0 = Instant::now();
        let arm = match frame {
            Some(raw) => {
                let t_s = now.saturating_duration_since(t.started).as_secs_f64();
                // A left/right swap is repaired before the smoothing and the arms'
                // histories, either of which would mix the two arms.
                let calibrated = [t.arms[0].bones(), t.arms[1].bones()];
                let sides = t.sides.observe(&raw, threshold, calibrated, t_s);
                engine.count_sides(&sides);
                if let Some((_, Some(person))) = seen.as_mut() {
                    crate::engine::relabel(person, sides.repair);
                }
                let mut frame = sides.repair.apply(&raw);
                smooth(t, &self.settings, &mut frame, dt_input);
                let history = [Side::Left, Side::Right]
                    .map(|side| t.arms[side as usize].observe(&frame, side, threshold, t_s));
                let bones = [t.arms[0].bones(), t.arms[1].bones()];
                let mut joints = engine.fill_frame(&frame, bones, &history, deadline).await?;
                mark(&mut joints, sides.repair);
                let side = self.robot.config.arm.index();
                let reference = crate::ik::fill::arm_bones(&frame, threshold, t.arms[side].bones());
                Some(Arm { joints, reference })
            }
            None => None,
        };
        // The speed check runs over the time between inputs, not between commands.
        let speed_ok = match (&arm, &t.previous_joints, dt_input) {
            (Some(a), Some(previous), Some(dt)) => crate::safety::plausibility::speed_plausible(
                crate::robot::mapping::arm_names(&self.robot),
                previous,
                &a.joints,
                dt,
            ),
            _ => true,
        };
        t.previous_joints = arm.as_ref().map(|a| a.joints.clone());
        latency.ik = ms(t0.elapsed());
        let joints = arm.as_ref().map(|a| a.joints.clone()).unwrap_or_default();
        let mut view = View {
            width: seen.as_ref().map_or(0, |s| s.0.width),
            height: seen.as_ref().map_or(0, |s| s.0.height),
            person: seen.as_ref().and_then(|(image, person)| {
                Some(crate::engine::person(
                    person.as_ref()?,
                    image.width,
                    image.height,
                    joints.clone(),
                ))
            }),
            joints,
            hands: None,
        };
        let hand = match (&self.settings.hand, seen) {
            (Some(h), Some((image, person))) => {
                let (hand, shown) = self.hand(h.side, &image, person.as_ref(), deadline).await?;
                view.hands = Some(shown.into_iter().collect());
                Some(hand)
            }
            _ => None,
        };
        Ok(Percept {
            capture_us,
            received,
            latency,
            tracked,
            events,
            arm,
            speed_ok,
            hand,
            view: Arc::new(view),
        })
    }

    /// The operator's hand in this frame: in the ROI tracked from the last frame, else
    /// from the body's wrist or the palm detector; and as `POST /v1/frames` shows it.
    async fn hand(
        &mut self,
        side: Side,
        image: &Arc<RgbImage>,
        person: Option<&PoseLandmarks>,
        deadline: Instant,
    ) -> Result<(Option<Hand>, Option<crate::engine::Hand>), EngineError> {
        use crate::engine::HandSource;
        use crate::hands::detector::landmarks_to_roi;
        use crate::hands::landmarks::Handedness;
        // MediaPipe labels assume a mirrored image (Handedness::of maps the person's side).
        let label = Handedness::of(side);
        let mut hand: Option<(Vec<[f32; 3]>, Hand)> = None;
        let mut shown = None;
        let roi = self
            .tracking
            .hand_roi
            .filter(|_| !self.settings.detect_every_frame);
        if let Some(roi) = roi {
            let found = self
                .engine
                .hands_in(image.clone(), vec![roi], deadline)
                .await?;
            // The tracked ROI holds the hand chosen before: identity comes from tracking,
            // not from re-classifying (the classifier can flip in a tight crop).
            if let Some(h) = found.into_iter().next() {
                shown = Some(crate::engine::hand(
                    &h,
                    HandSource::Tracked,
                    image.width,
                    image.height,
                ));
                hand = Some((
                    h.landmarks,
                    Hand {
                        world: h.world,
                        score: h.score,
                        tracked: true,
                    },
                ));
            }
        }
        if hand.is_none() {
            let (found, source) = self.engine.locate_hands(image, person, deadline).await?;
            hand = found.into_iter().find(|h| h.handedness == label).map(|h| {
                shown = Some(crate::engine::hand(&h, source, image.width, image.height));
                (
                    h.landmarks,
                    Hand {
                        world: h.world,
                        score: h.score,
                        tracked: false,
                    },
                )
            });
        }
        self.tracking.hand_roi = hand
            .as_ref()
            .and_then(|(lm, _)| landmarks_to_roi(lm, image.width, image.height));
        Ok((hand.map(|(_, h)| h), shown))
    }
}

/// One-Euro filtering of the world keypoints, per coordinate; missing joints reset their
/// filters.
fn smooth(t: &mut Tracking, settings: &SessionSettings, frame: &mut Frame, dt: Option<f64>) {
    let Some(params) = settings.filter else {
        return;
    };
    for (o, f) in frame.iter_mut().zip(&mut t.filters) {
        match o {
            Some(o) => {
                let dt = dt.unwrap_or(0.0);
                let p = &mut o.position;
                p.x = f[0].filter(p.x as f64, dt, &params) as f32;
                p.y = f[1].filter(p.y as f64, dt, &params) as f32;
                p.z = f[2].filter(p.z as f64, dt, &params) as f32;
            }
            None => f.iter_mut().for_each(OneEuro::reset),
        }
    }
}
