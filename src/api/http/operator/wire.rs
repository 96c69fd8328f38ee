//! The JSON an operator station is sent, shared by the REST routes and the WebSocket
//! (docs/operator.md): a perceived result in the shapes of `POST /v1/frames`.

use serde::Serialize;

use crate::engine::{Hand, Person};
use crate::robot::retarget::Command;
use crate::teleop::operator::ControllerState;
use crate::teleop::types::Step;

/// Milliseconds per stage of one input, and from its arrival to its command.
#[derive(Clone, Copy, Debug, Default, Serialize, utoipa::ToSchema)]
pub struct OperatorLatency {
    pub queued: f64,
    pub decode: f64,
    pub detect: f64,
    pub landmarks: f64,
    pub ik: f64,
    pub retarget: f64,
    pub total: f64,
}

/// The command built from one operator input, and what perception saw in it.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct OperatorResult {
    /// The input's capture time as the operator sent it (µs, its clock).
    pub capture_us: u64,
    /// The session's command sequence number (the controller's stream carries the same).
    pub seq: u64,
    /// The frame's size in pixels; 0 for keypoints.
    pub width: u32,
    pub height: u32,
    /// The tracked person (at most one), as `POST /v1/frames` shows people.
    pub people: Vec<Person>,
    /// The driving arm's filled joints (also for keypoint inputs).
    pub joints: Vec<crate::ik::fill::Joint>,
    /// The operator's hand, when the session drives a robot hand.
    pub hands: Option<Vec<Hand>>,
    /// The governed command the controller was sent.
    pub command: Command,
    /// The robot hand's command, when the session has one.
    pub hand_command: Option<Command>,
    pub latency: OperatorLatency,
}

/// The REST answer: the result, who the operator is, and the controller's state.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct OperatorResponse {
    pub robot_id: String,
    pub operator_id: String,
    #[serde(flatten)]
    pub result: OperatorResult,
    pub controller: ControllerState,
}

/// `step` as its operator is shown it, `hands` only when asked for.
pub fn result(step: &Step, hands: bool) -> OperatorResult {
    let view = step.view.as_deref();
    let l = step.latency;
    let total = step.received.map(|r| r.elapsed()).unwrap_or_default();
    OperatorResult {
        capture_us: step.capture_us,
        seq: step.seq,
        width: view.map_or(0, |v| v.width),
        height: view.map_or(0, |v| v.height),
        people: view.and_then(|v| v.person.clone()).into_iter().collect(),
        joints: view.map(|v| v.joints.clone()).unwrap_or_default(),
        hands: view.and_then(|v| v.hands.clone()).filter(|_| hands),
        command: step.command.clone(),
        hand_command: step.hand.as_ref().map(|h| h.0.clone()),
        latency: OperatorLatency {
            queued: l.queued,
            decode: l.decode,
            detect: l.detect,
            landmarks: l.landmarks,
            ik: l.ik,
            retarget: l.retarget,
            total: total.as_secs_f64() * 1e3,
        },
    }
}
