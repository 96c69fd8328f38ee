//! What flows through a teleop session: the client's inputs, the events it is told
//! about, and the governed steps it is sent. Shared by the run loop and the session.

use crate::request::KeypointIn;
use crate::robot::retarget::Command;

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
    /// The client's capture time, echoed in the command.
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

/// A robot's measured joint state as its controller reports it (not yet validated).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MeasuredState {
    pub positions: Vec<f64>,
    pub velocities: Vec<f64>,
    /// When it was measured (server clock, µs since the Unix epoch); 0: as it arrives.
    pub time_us: u64,
}

/// Something a client should know about its session.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum SessionEvent {
    TrackingLost,
    TrackingFound,
    /// Input stopped for longer than the hold timeout; the robot holds.
    Watchdog,
    /// The robot's e-stop is latched (by this session, another, or StopAll).
    EStop {
        reason: String,
    },
    Resumed,
    /// The server is shutting down; this was the final HOLD.
    Shutdown,
    /// An input or control message was refused (it changed nothing); the message says why.
    InputRejected {
        message: String,
    },
    /// Another client took the robot over; this session ends.
    TakenOver {
        by: String,
    },
    /// Measured and commanded positions diverged; the robot holds, latched.
    TrackingError {
        detail: String,
    },
    /// No valid input for the idle timeout; this session ends.
    IdleTimeout,
    /// The operator's pose is reached after a start or resume.
    Engaged,
    /// An operator station attached to the robot: its inputs drive the session now, and
    /// the controller's own frames and keypoints are refused.
    OperatorAttached {
        operator: String,
    },
    /// The operator station detached (`reason` says why).
    OperatorDetached {
        operator: String,
        reason: String,
    },
}

impl SessionEvent {
    /// What a client is told about it, for people.
    pub fn detail(&self) -> String {
        match self {
            SessionEvent::TrackingLost
            | SessionEvent::TrackingFound
            | SessionEvent::Resumed
            | SessionEvent::Engaged => String::new(),
            SessionEvent::Watchdog => "no valid input; holding".to_string(),
            SessionEvent::EStop { reason } => reason.clone(),
            SessionEvent::Shutdown => "server shutting down".to_string(),
            SessionEvent::InputRejected { message } => message.clone(),
            SessionEvent::TakenOver { by } => format!("taken over by client {by:?}"),
            SessionEvent::TrackingError { detail } => detail.clone(),
            SessionEvent::IdleTimeout => "no valid input; session ended".to_string(),
            SessionEvent::OperatorAttached { operator } => operator.clone(),
            SessionEvent::OperatorDetached { operator, reason } => format!("{operator}: {reason}"),
        }
    }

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
            SessionEvent::TakenOver { .. } => "taken_over",
            SessionEvent::TrackingError { .. } => "tracking_error",
            SessionEvent::IdleTimeout => "idle_timeout",
            SessionEvent::Engaged => "engaged",
            SessionEvent::OperatorAttached { .. } => "operator_attached",
            SessionEvent::OperatorDetached { .. } => "operator_detached",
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

/// Why a step holds instead of following the operator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HoldKind {
    /// The robot's stop latch is set (e-stop, StopAll).
    EStop,
    /// The robot's stop latch is set by a tracking error.
    TrackingError,
    /// No valid input for the hold timeout.
    Watchdog,
    /// The server is shutting down.
    Shutdown,
}

/// One governed command and what happened on the way.
#[derive(Clone, Debug)]
pub struct Step {
    /// Set by the run loop: one more per command of the session.
    pub seq: u64,
    /// Set by the run loop: when the robot should be there (server clock, µs since the
    /// Unix epoch).
    pub execute_at_us: u64,
    /// The input's capture time; 0 for a step between inputs.
    pub capture_us: u64,
    /// When its input arrived; `None` for a step between inputs.
    pub received: Option<std::time::Instant>,
    pub command: Command,
    /// The robot hand's command, when the session has one, and whether its ROI was tracked.
    pub hand: Option<(Command, bool)>,
    pub tracked: bool,
    pub latency: StepLatency,
    pub events: Vec<SessionEvent>,
    /// What perception saw in the step's input (people, hands), for an operator's
    /// display; `None` for a step between inputs.
    pub view: Option<std::sync::Arc<View>>,
}

/// What perception saw in one input, in the shapes of `POST /v1/frames`.
#[derive(Clone, Debug, Default)]
pub struct View {
    /// The image's size; 0 for a keypoints input.
    pub width: u32,
    pub height: u32,
    /// The tracked person of a frame input (image keypoints, filled joints).
    pub person: Option<crate::engine::Person>,
    /// The driving arm's filled joints (a keypoints input has no image person).
    pub joints: Vec<crate::ik::fill::Joint>,
    /// The operator's hand, when the session drives a robot hand (empty: not seen).
    pub hands: Option<Vec<crate::engine::Hand>>,
}
