//! One teleop session: the state a stream keeps between frames and the step that turns
//! one input into one governed command. Transport-neutral: the gRPC layer feeds it inputs
//! and ticks and sends what it returns.
//!
//! Per session: the tracked ROI (the detector runs only when tracking is lost), One-Euro
//! filters on the world keypoints, bone-length calibration for IK, the previous frame's
//! joints (speed plausibility), and the governor with the last command and its velocities.

use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::engine::{Engine, EngineError};
use crate::ik::fill::{Frame, Joint, Observed};
use crate::ik::history::ArmHistory;
use crate::ik::Point;
use crate::pose::pipeline::PosePipeline;
use crate::pose::topology::Side;
use crate::request::{InvalidInput, KeypointIn, KeypointsRequest};
use crate::robot::retarget::{
    command as retarget, hold_all, scaled_governor_for, Command, Flag, Inputs, RetargetMode,
};
use crate::safety::governor::Governor;
use crate::vision::image::RgbImage;
use crate::vision::rect::NormRect;

use super::filter::{OneEuro, OneEuroParams};

/// What a client chose for its session, validated against the server's bounds.
#[derive(Clone, Debug, PartialEq)]
pub struct SessionSettings {
    pub robot: String,
    pub mode: RetargetMode,
    pub client_id: String,
    pub hold_timeout: Duration,
    /// `None`: raw keypoints.
    pub filter: Option<OneEuroParams>,
    /// Scales the robot's velocity and acceleration limits, (0, 1].
    pub speed_scale: f64,
    pub detect_every_frame: bool,
    /// A robot hand driven by the operator's hand, if any.
    pub hand: Option<HandSettings>,
    /// The least time between processed inputs (`max_rate_hz`), if limited.
    pub min_interval: Option<Duration>,
}

/// A session's robot hand.
#[derive(Clone, Debug, PartialEq)]
pub struct HandSettings {
    pub robot: String,
    pub mode: crate::robot::hand::HandMode,
    /// The person's hand that drives it.
    pub side: Side,
}

/// A session request as a client sends it; zeros mean "the server's default".
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SessionRequest {
    pub robot: String,
    pub mode: RetargetMode,
    pub client_id: String,
    pub hold_timeout_ms: u32,
    pub filter: Option<OneEuroParams>,
    pub disable_filter: bool,
    pub speed_scale: f32,
    pub detect_every_frame: bool,
    /// Empty for none.
    pub hand_robot: String,
    /// "", "vector" or "direct".
    pub hand_mode: String,
    /// "", "right" or "left".
    pub hand_side: String,
    /// 0 for unlimited.
    pub max_rate_hz: f32,
}

impl SessionRequest {
    /// Fills defaults and checks every value against the server's bounds.
    ///
    /// ```
    /// use posebridge::config::TeleopConfig;
    /// use posebridge::teleop::session::SessionRequest;
    /// let c = TeleopConfig::default();
    /// let ok = SessionRequest { robot: "ur5e".into(), ..Default::default() };
    /// assert_eq!(ok.settings(&c).unwrap().hold_timeout.as_millis(), 100); // the default
    /// let at_max = SessionRequest { hold_timeout_ms: 1000, ..ok.clone() };
    /// assert!(at_max.settings(&c).is_ok());
    /// let over = SessionRequest { hold_timeout_ms: 1001, ..ok.clone() };
    /// assert_eq!(over.settings(&c).unwrap_err().field, "config.hold_timeout_ms");
    /// let fast = SessionRequest { speed_scale: 1.5, ..ok };
    /// assert_eq!(fast.settings(&c).unwrap_err().field, "config.speed_scale");
    /// ```
    pub fn settings(
        &self,
        bounds: &crate::config::TeleopConfig,
    ) -> Result<SessionSettings, InvalidInput> {
        if self.robot.is_empty() {
            return Err(InvalidInput::new(
                "config.robot",
                "name a robot (ListRobots)",
            ));
        }
        if self.client_id.len() > 128 {
            return Err(InvalidInput::new("config.client_id", "at most 128 bytes"));
        }
        let hold = match self.hold_timeout_ms {
            0 => bounds.hold_timeout_ms,
            ms => ms as u64,
        };
        let hold_ok = (bounds.min_hold_timeout_ms..=bounds.max_hold_timeout_ms).contains(&hold);
        if !hold_ok {
            return Err(InvalidInput::new(
                "config.hold_timeout_ms",
                format!(
                    "{hold} ms is outside the server's [{}, {}] ms",
                    bounds.min_hold_timeout_ms, bounds.max_hold_timeout_ms
                ),
            ));
        }
        let speed_scale = match self.speed_scale {
            0.0 => 1.0,
            s => s as f64,
        };
        let speed_ok = speed_scale > 0.0 && speed_scale <= 1.0;
        if !speed_ok {
            return Err(InvalidInput::new("config.speed_scale", "must be in (0, 1]"));
        }
        let filter = if self.disable_filter {
            None
        } else {
            let p = self.filter.unwrap_or_default();
            let d = OneEuroParams::default();
            let or = |v: f64, default: f64| if v == 0.0 { default } else { v };
            let p = OneEuroParams {
                min_cutoff: or(p.min_cutoff, d.min_cutoff),
                beta: p.beta,
                d_cutoff: or(p.d_cutoff, d.d_cutoff),
            };
            let p = if self.filter.is_none() { d } else { p };
            let ok = (0.001..=100.0).contains(&p.min_cutoff)
                && (0.0..=1000.0).contains(&p.beta)
                && (0.001..=100.0).contains(&p.d_cutoff);
            if !ok {
                return Err(InvalidInput::new(
                    "config.filter",
                    "min_cutoff and d_cutoff in [0.001, 100] Hz, beta in [0, 1000]",
                ));
            }
            Some(p)
        };
        let hand = if self.hand_robot.is_empty() {
            None
        } else {
            let mode = crate::robot::hand::HandMode::parse(&self.hand_mode).ok_or_else(|| {
                InvalidInput::new(
                    "config.hand_mode",
                    format!("{:?}: use vector or direct", self.hand_mode),
                )
            })?;
            let side = crate::robot::hand::parse_side(&self.hand_side).ok_or_else(|| {
                InvalidInput::new(
                    "config.hand_side",
                    format!("{:?}: use right or left", self.hand_side),
                )
            })?;
            Some(HandSettings {
                robot: self.hand_robot.clone(),
                mode,
                side,
            })
        };
        let min_interval = match self.max_rate_hz {
            0.0 => None,
            hz if (1.0..=240.0).contains(&hz) => Some(Duration::from_secs_f64(1.0 / hz as f64)),
            hz => {
                return Err(InvalidInput::new(
                    "config.max_rate_hz",
                    format!("{hz} Hz is outside [1, 240] (0 for unlimited)"),
                ))
            }
        };
        Ok(SessionSettings {
            min_interval,
            hand,
            robot: self.robot.clone(),
            mode: self.mode,
            client_id: self.client_id.clone(),
            hold_timeout: Duration::from_millis(hold),
            filter,
            speed_scale,
            detect_every_frame: self.detect_every_frame,
        })
    }
}

/// One input from the client.
#[derive(Clone, Debug)]
pub enum SessionInput {
    /// An encoded JPEG or PNG.
    Encoded {
        bytes: bytes::Bytes,
        capture_us: u64,
    },
    /// Packed RGB.
    Raw {
        width: u32,
        height: u32,
        rgb: Vec<u8>,
        capture_us: u64,
    },
    /// World keypoints from the client's own tracker.
    Keypoints {
        keypoints: Vec<KeypointIn>,
        capture_us: u64,
    },
}

impl SessionInput {
    pub fn capture_us(&self) -> u64 {
        match self {
            SessionInput::Encoded { capture_us, .. }
            | SessionInput::Raw { capture_us, .. }
            | SessionInput::Keypoints { capture_us, .. } => *capture_us,
        }
    }

    /// `frame` or `keypoints`, for metrics.
    pub fn kind(&self) -> &'static str {
        match self {
            SessionInput::Encoded { .. } | SessionInput::Raw { .. } => "frame",
            SessionInput::Keypoints { .. } => "keypoints",
        }
    }
}

/// Something a client should know about its session.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SessionEvent {
    TrackingLost,
    TrackingFound,
    /// Input stopped for longer than the hold timeout; the robot holds.
    Watchdog,
    EStop {
        reason: String,
    },
    Resumed,
    /// The server is shutting down; this was the final HOLD.
    Shutdown,
    /// An input was refused (it changed nothing); the message says why.
    InputRejected {
        message: String,
    },
}

impl SessionEvent {
    /// The metrics label.
    pub fn kind(&self) -> &'static str {
        match self {
            SessionEvent::TrackingLost => "tracking_lost",
            SessionEvent::TrackingFound => "tracking_found",
            SessionEvent::Watchdog => "watchdog",
            SessionEvent::EStop { .. } => "estop",
            SessionEvent::Resumed => "resumed",
            SessionEvent::Shutdown => "shutdown",
            SessionEvent::InputRejected { .. } => "input_rejected",
        }
    }
}

/// Milliseconds spent on one input.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepLatency {
    pub queued: f64,
    pub decode: f64,
    pub detect: f64,
    pub landmarks: f64,
    pub ik: f64,
    pub retarget: f64,
}

/// One governed command and what happened on the way.
#[derive(Clone, Debug)]
pub struct Step {
    pub seq: u64,
    pub capture_us: u64,
    pub command: Command,
    /// The robot hand's command, when the session has one, and whether its ROI was tracked.
    pub hand: Option<(Command, bool)>,
    pub tracked: bool,
    pub latency: StepLatency,
    pub events: Vec<SessionEvent>,
}

/// A session's state.
pub struct Session {
    engine: Arc<Engine>,
    settings: SessionSettings,
    governor: Governor,
    roi: Option<NormRect>,
    filters: Vec<[OneEuro; 3]>,
    /// Per arm: calibrated bones and the sequence model's history.
    arms: [ArmHistory; 2],
    started: Instant,
    previous_joints: Option<Vec<Joint>>,
    last_input: Option<Instant>,
    last_step: Instant,
    last_valid: Instant,
    seq: u64,
    estop: bool,
    watchdog_holding: bool,
    person_present: Option<bool>,
    hand: Option<HandState>,
}

/// A hand as a frame showed it: landmarks (normalised image), world landmarks (metres),
/// and its hand flag.
type SeenHand = (Vec<[f32; 3]>, Vec<[f32; 3]>, f32);

/// A session's robot-hand state: its governor and the hand ROI tracked between frames.
struct HandState {
    governor: Governor,
    roi: Option<NormRect>,
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

impl Session {
    /// A session for `settings.robot` (NOT_FOUND when unknown), the robot at home, at rest.
    pub fn new(engine: Arc<Engine>, settings: SessionSettings) -> Result<Self, EngineError> {
        let robot = engine.robot(&settings.robot)?;
        let governor = scaled_governor_for(robot, None, settings.speed_scale);
        if settings.mode == RetargetMode::Cartesian && robot.config.cartesian.is_none() {
            return Err(EngineError::InvalidInput(InvalidInput::new(
                "config.mode",
                format!("robot {} has no cartesian mode", robot.name),
            )));
        }
        let hand = match &settings.hand {
            Some(h) => Some(HandState {
                governor: engine.robot_hand(&h.robot)?.governor(None),
                roi: None,
            }),
            None => None,
        };
        let now = Instant::now();
        Ok(Self {
            hand,
            engine,
            settings,
            governor,
            roi: None,
            filters: vec![Default::default(); crate::pose::topology::BODY_LANDMARKS],
            arms: [ArmHistory::new(30), ArmHistory::new(30)],
            started: now,
            previous_joints: None,
            last_input: None,
            last_step: now,
            last_valid: now,
            seq: 0,
            estop: false,
            watchdog_holding: false,
            person_present: None,
        })
    }

    pub fn settings(&self) -> &SessionSettings {
        &self.settings
    }

    /// The robot's joint names.
    pub fn joint_names(&self) -> Vec<String> {
        self.engine
            .robot(&self.settings.robot)
            .map(|r| {
                r.model
                    .joint_names()
                    .iter()
                    .map(|s| s.to_string())
                    .collect()
            })
            .unwrap_or_default()
    }

    pub fn is_estopped(&self) -> bool {
        self.estop
    }

    /// Latches the e-stop; returns whether it was newly latched.
    pub fn estop(&mut self) -> bool {
        !std::mem::replace(&mut self.estop, true)
    }

    /// Releases the e-stop; returns whether it was latched.
    pub fn resume(&mut self) -> bool {
        std::mem::replace(&mut self.estop, false)
    }

    fn next_seq(&mut self) -> u64 {
        self.seq += 1;
        self.seq
    }

    /// Governs one step of holding every joint (decelerating within the acceleration
    /// limits), flagged with `flags`.
    pub fn hold(&mut self, now: Instant, flags: &[Flag]) -> Result<Step, EngineError> {
        let robot = self.engine.robot(&self.settings.robot)?;
        let dt = now.saturating_duration_since(self.last_step).as_secs_f64();
        self.last_step = now;
        let command = hold_all(robot, &mut self.governor, Some(dt), flags);
        self.engine.count_interventions(&command);
        let hand = self.hold_hand(Some(dt), flags).map(|c| (c, false));
        Ok(Step {
            seq: self.next_seq(),
            capture_us: 0,
            hand,
            command,
            tracked: false,
            latency: StepLatency::default(),
            events: Vec::new(),
        })
    }

    /// Whether the robot (or its hand) is still moving (a hold has more decelerating to do).
    pub fn moving(&self) -> bool {
        let hand = self
            .hand
            .as_ref()
            .is_some_and(|h| h.governor.state().velocities.iter().any(|v| *v != 0.0));
        hand || self.governor.state().velocities.iter().any(|v| *v != 0.0)
    }

    /// One hold step of the robot hand, if the session has one.
    fn hold_hand(&mut self, dt: Option<f64>, flags: &[Flag]) -> Option<Command> {
        let settings = self.settings.hand.as_ref()?;
        let state = self.hand.as_mut()?;
        let robot = self.engine.robot_hand(&settings.robot).ok()?;
        let n = robot.model.dof();
        let out = state
            .governor
            .step(&vec![f64::NAN; n], &vec![false; n], dt.unwrap_or(0.0));
        let names = robot.model.joints.iter().map(|j| j.name.clone()).collect();
        let command = crate::robot::retarget::assemble(&robot.name, names, out, flags);
        self.engine.count_interventions(&command);
        Some(command)
    }

    /// The robot hand's command from this frame: the hand in the ROI tracked from the last
    /// frame, else from the body's wrist or the palm detector; the chosen hand's landmarks
    /// drive the hand robot; with no hand it holds.
    async fn hand_step(
        &mut self,
        image: &Arc<RgbImage>,
        person: Option<&crate::pose::landmarks::PoseLandmarks>,
        dt: f64,
        deadline: Instant,
    ) -> Result<Option<(Command, bool)>, EngineError> {
        use crate::hands::detector::landmarks_to_roi;
        use crate::hands::landmarks::Handedness;
        let (Some(settings), Some(state)) = (self.settings.hand.clone(), self.hand.as_mut()) else {
            return Ok(None);
        };
        let robot = self.engine.robot_hand(&settings.robot)?;
        // MediaPipe labels assume a mirrored image: the person's right hand is `Left`.
        let label = Handedness::of(settings.side);
        let mut tracked = false;
        // Landmarks (normalised image), world landmarks (metres), hand flag.
        let mut hand: Option<SeenHand> = None;
        if let Some(roi) = state.roi.filter(|_| !self.settings.detect_every_frame) {
            let found = self
                .engine
                .hands_in(image.clone(), vec![roi], deadline)
                .await?;
            // The tracked ROI holds the hand chosen before: identity comes from tracking,
            // not from re-classifying (the classifier can flip in a tight crop).
            if let Some(h) = found.into_iter().next() {
                hand = Some((h.landmarks, h.world, h.score));
                tracked = true;
            }
        }
        if hand.is_none() {
            let (found, _) = self.engine.locate_hands(image, person, deadline).await?;
            hand = found
                .into_iter()
                .find(|h| h.handedness == label)
                .map(|h| (h.landmarks, h.world, h.score));
        }
        state.roi = hand
            .as_ref()
            .and_then(|(lm, _, _)| landmarks_to_roi(lm, image.width, image.height));
        let command = match hand {
            Some((_, world, score)) => crate::robot::hand::hand_command(
                robot,
                settings.mode,
                &world,
                score,
                settings.side,
                &mut state.governor,
                Some(dt),
            ),
            None => {
                let n = robot.model.dof();
                let out = state.governor.step(&vec![f64::NAN; n], &vec![false; n], dt);
                let names = robot.model.joints.iter().map(|j| j.name.clone()).collect();
                crate::robot::retarget::assemble(&robot.name, names, out, &[])
            }
        };
        self.engine.count_interventions(&command);
        Ok(Some((command, tracked)))
    }

    /// The watchdog: when no valid input came for the hold timeout, one HOLD step (and a
    /// `Watchdog` event the first time); `None` while input is fresh or once the robot is
    /// at rest in the hold.
    pub fn watchdog(&mut self, now: Instant) -> Option<Result<Step, EngineError>> {
        let stale = now.saturating_duration_since(self.last_valid) >= self.settings.hold_timeout;
        if !stale {
            return None;
        }
        let first = !self.watchdog_holding;
        if !first && !self.moving() {
            return None;
        }
        self.watchdog_holding = true;
        Some(self.hold(now, &[Flag::Watchdog]).map(|mut step| {
            if first {
                step.events.push(SessionEvent::Watchdog);
            }
            step
        }))
    }

    /// One input → one governed command. An input that is refused (undecodable, invalid
    /// keypoints) is an error and changes nothing; it does not feed the watchdog.
    pub async fn process(
        &mut self,
        input: SessionInput,
        received: Instant,
    ) -> Result<Step, EngineError> {
        let started = Instant::now();
        let mut latency = StepLatency {
            queued: ms(started.saturating_duration_since(received)),
            ..Default::default()
        };
        let deadline = started + self.engine.config().request_timeout();
        let capture_us = input.capture_us();
        let threshold = self.engine.config().ik.threshold;
        let mut events = Vec::new();
        let mut tracked = false;
        // The frame and its person, kept for the hand step.
        let mut seen: Option<(Arc<RgbImage>, Option<crate::pose::landmarks::PoseLandmarks>)> = None;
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
            SessionInput::Encoded { .. } | SessionInput::Raw { .. } => {
                let t = Instant::now();
                let image = match input {
                    SessionInput::Encoded { bytes, .. } => self.engine.decode_frame(bytes).await?,
                    SessionInput::Raw {
                        width, height, rgb, ..
                    } => self.engine.raw_frame(width, height, rgb)?,
                    // Keypoints took the arm above.
                    SessionInput::Keypoints { .. } => {
                        return Err(EngineError::Internal {
                            message: "keypoints input in the frame path".to_string(),
                        })
                    }
                };
                latency.decode = ms(t.elapsed());
                let image = Arc::new(image);
                let roi = self.roi.filter(|_| !self.settings.detect_every_frame);
                let (person, timings, was_tracked) = self
                    .engine
                    .track_person(image.clone(), roi, deadline)
                    .await?;
                latency.detect = ms(timings.detect);
                latency.landmarks = ms(timings.landmarks);
                tracked = was_tracked;
                self.roi = person
                    .as_ref()
                    .and_then(|p| PosePipeline::next_roi(p, image.width, image.height));
                let present = person.is_some();
                match (self.person_present, present) {
                    (Some(true), false) => events.push(SessionEvent::TrackingLost),
                    (Some(false) | None, true) => events.push(SessionEvent::TrackingFound),
                    _ => {}
                }
                self.person_present = Some(present);
                let frame = person.as_ref().map(|p| {
                    std::array::from_fn(|i| {
                        Some(Observed {
                            position: Point::from(p.world[i]),
                            visibility: p.landmarks[i].visibility,
                        })
                    })
                });
                seen = Some((image, person));
                frame
            }
        };
        // A valid input arrived: the watchdog is satisfied even if nobody is in view (then
        // the robot holds by confidence, decelerating, like any lost joint).
        let now = Instant::now();
        let dt_input = self
            .last_input
            .map(|t| now.saturating_duration_since(t).as_secs_f64());
        self.last_input = Some(now);
        self.last_valid = now;
        self.watchdog_holding = false;

        let t = Instant::now();
        let joints = match frame {
            Some(mut frame) => {
                self.smooth(&mut frame, dt_input);
                let t_s = now.saturating_duration_since(self.started).as_secs_f64();
                let history = [Side::Left, Side::Right]
                    .map(|side| self.arms[side as usize].observe(&frame, side, threshold, t_s));
                let bones = [self.arms[0].bones(), self.arms[1].bones()];
                Some((
                    self.engine
                        .fill_frame(&frame, bones, &history, deadline)
                        .await?,
                    frame,
                ))
            }
            None => None,
        };
        latency.ik = ms(t.elapsed());

        let t = Instant::now();
        let robot = self.engine.robot(&self.settings.robot)?;
        let dt = now.saturating_duration_since(self.last_step).as_secs_f64();
        self.last_step = now;
        let command = match (&joints, self.estop) {
            (_, true) => hold_all(robot, &mut self.governor, Some(dt), &[Flag::EStop]),
            (None, false) => hold_all(robot, &mut self.governor, Some(dt), &[]),
            (Some((joints, frame)), false) => {
                let side = robot.config.arm.index();
                let reference =
                    crate::ik::fill::arm_bones(frame, threshold, self.arms[side].bones());
                let inputs = Inputs {
                    joints,
                    previous_joints: self.previous_joints.as_deref(),
                    dt: Some(dt),
                    reference: &reference,
                };
                retarget(robot, self.settings.mode, &mut self.governor, &inputs)
                    .unwrap_or_else(|| hold_all(robot, &mut self.governor, Some(dt), &[]))
            }
        };
        self.previous_joints = joints.map(|(j, _)| j);
        self.engine.count_interventions(&command);
        let hand = match (&seen, self.estop) {
            (Some((image, person)), false) => {
                self.hand_step(image, person.as_ref(), dt, deadline).await?
            }
            (_, estop) => {
                let flags: &[Flag] = if estop { &[Flag::EStop] } else { &[] };
                self.hold_hand(Some(dt), flags).map(|c| (c, false))
            }
        };
        latency.retarget = ms(t.elapsed());
        Ok(Step {
            seq: self.next_seq(),
            capture_us,
            hand,
            command,
            tracked,
            latency,
            events,
        })
    }

    /// One-Euro filtering of the world keypoints, per coordinate; missing joints reset
    /// their filters.
    fn smooth(&mut self, frame: &mut Frame, dt: Option<f64>) {
        let Some(params) = self.settings.filter else {
            return;
        };
        for (o, f) in frame.iter_mut().zip(&mut self.filters) {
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
}
