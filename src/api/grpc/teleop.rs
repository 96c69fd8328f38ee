//! The `posebridge.v1.Teleop` bidirectional stream: message conversion only. The session
//! (registry, run loop, perception, governor) is `crate::teleop`; this reads the
//! configuration, opens the session, and then turns wire messages into the session's
//! inputs, control messages and e-stops, and its outputs into replies.

use std::sync::Arc;

use futures::StreamExt;
use tokio_util::sync::CancellationToken;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::{Code, Request, Response, Status, Streaming};

use super::error::{invalid, status};
use super::{convert, observe, pb};
use crate::robot::retarget::RetargetMode;
use crate::teleop::error::TeleopError;
use crate::teleop::filter::OneEuroParams;
use crate::teleop::latch::StopKind;
use crate::teleop::run::{Control, Handle, Output};
use crate::teleop::sessions::{check_reason, Opened, Sessions};
use crate::teleop::settings::{SessionRequest, SessionSettings};
use crate::teleop::types::{MeasuredState, SessionEvent, SessionInput, Step};

type Reply = Result<pb::TeleopReply, Status>;

pub struct TeleopService {
    sessions: Arc<Sessions>,
    shutdown: CancellationToken,
}

impl TeleopService {
    pub fn new(sessions: Arc<Sessions>, shutdown: CancellationToken) -> Self {
        Self { sessions, shutdown }
    }
}

/// The status for a teleop error: every variant mapped, the engine's by its own map.
pub fn teleop_status(e: &TeleopError) -> Status {
    let code = match e {
        TeleopError::Engine(e) => return status(e),
        TeleopError::Held { .. } | TeleopError::OperatorHeld { .. } => Code::AlreadyExists,
        TeleopError::TooManySessions { .. } | TeleopError::TooManyRobots { .. } => {
            Code::ResourceExhausted
        }
        TeleopError::Busy { .. } => Code::Unavailable,
        TeleopError::NotOwner(_) | TeleopError::NoController { .. } => Code::FailedPrecondition,
    };
    let mut s = Status::new(code, e.to_string());
    if let Ok(kind) = e.kind().parse() {
        s.metadata_mut().insert("posebridge-kind", kind);
    }
    if let TeleopError::NotOwner(n) = e {
        let m = s.metadata_mut();
        m.insert(
            "posebridge-field",
            MetadataValue::from_static("config.robot_id"),
        );
        m.insert(crate::api::OWNER_HEADER, MetadataValue::from(n.owner));
    }
    s
}

/// Refuses a stream whose `x-posebridge-robot-id` metadata (what the router hashed to pick
/// the replica) names another robot than its `SessionConfig` (whose empty `robot_id`
/// means the robot's name): the client's two ids disagree, and which one it meant is not
/// for the server to guess.
fn check_routing(header: Option<&MetadataValue<Ascii>>, robot_id: &str) -> Result<(), Status> {
    match header {
        Some(h) if h.as_encoded_bytes() != robot_id.as_bytes() => Err(invalid(
            crate::api::ROBOT_ID_HEADER,
            format!(
                "{:?} differs from the SessionConfig's robot_id {robot_id:?}; send the same id (the router hashes the metadata)",
                String::from_utf8_lossy(h.as_encoded_bytes())
            ),
        )),
        _ => Ok(()),
    }
}

fn state(s: pb::RobotState) -> MeasuredState {
    MeasuredState {
        positions: s.positions,
        velocities: s.velocities,
        time_us: s.time_us,
    }
}

fn session_request(c: pb::SessionConfig) -> Result<SessionRequest, Status> {
    Ok(SessionRequest {
        robot: c.robot,
        robot_id: c.robot_id,
        take_over: c.take_over,
        robot_state: c.robot_state.map(state),
        mode: convert::mode(c.mode, "config.mode")?,
        client_id: c.client_id,
        hold_timeout_ms: c.hold_timeout_ms,
        filter: c.filter.map(|f| OneEuroParams {
            min_cutoff: f.min_cutoff as f64,
            beta: f.beta as f64,
            d_cutoff: f.d_cutoff as f64,
        }),
        disable_filter: c.disable_filter,
        speed_scale: c.speed_scale,
        detect_every_frame: c.detect_every_frame,
        hand_robot: c.hand_robot,
        hand_mode: c.hand_mode,
        hand_side: c.hand_side,
        max_rate_hz: c.max_rate_hz,
    })
}

fn settings_reply(s: &SessionSettings) -> pb::SessionConfig {
    let f = s.filter.unwrap_or_default();
    pb::SessionConfig {
        robot: s.robot.clone(),
        robot_id: s.robot_id.clone(),
        take_over: s.take_over,
        robot_state: None,
        mode: match s.mode {
            RetargetMode::Joint => pb::RetargetMode::Joint,
            RetargetMode::Cartesian => pb::RetargetMode::Cartesian,
        } as i32,
        client_id: s.client_id.clone(),
        hold_timeout_ms: s.hold_timeout.as_millis() as u32,
        filter: s.filter.map(|_| pb::OneEuro {
            min_cutoff: f.min_cutoff as f32,
            beta: f.beta as f32,
            d_cutoff: f.d_cutoff as f32,
        }),
        disable_filter: s.filter.is_none(),
        speed_scale: s.speed_scale as f32,
        detect_every_frame: s.detect_every_frame,
        hand_robot: s.hand.as_ref().map(|h| h.robot.clone()).unwrap_or_default(),
        hand_mode: match s.hand.as_ref().map(|h| h.mode) {
            Some(crate::robot::hand::HandMode::Direct) => "direct",
            Some(crate::robot::hand::HandMode::Vector) => "vector",
            None => "",
        }
        .to_string(),
        hand_side: s.hand.as_ref().map_or("", |h| h.side.as_str()).to_string(),
        max_rate_hz: s
            .min_interval
            .map_or(0.0, |d| (1.0 / d.as_secs_f64()) as f32),
    }
}

#[tonic::async_trait]
impl pb::teleop_server::Teleop for TeleopService {
    type StreamStream = futures::stream::BoxStream<'static, Reply>;

    async fn stream(
        &self,
        request: Request<Streaming<pb::TeleopRequest>>,
    ) -> Result<Response<Self::StreamStream>, Status> {
        let metrics = self.sessions.metrics();
        // Every answer, refusals too, says which replica gave it.
        let replica = MetadataValue::from(self.sessions.shard().ordinal);
        match observe(&metrics, "Teleop.Stream", self.open(request)).await {
            Ok(mut r) => {
                r.metadata_mut().insert(crate::api::REPLICA_HEADER, replica);
                Ok(r)
            }
            Err(mut s) => {
                s.metadata_mut().insert(crate::api::REPLICA_HEADER, replica);
                Err(s)
            }
        }
    }
}

impl TeleopService {
    /// Reads and checks the configuration, then starts the session and its reader.
    async fn open(
        &self,
        request: Request<Streaming<pb::TeleopRequest>>,
    ) -> Result<Response<futures::stream::BoxStream<'static, Reply>>, Status> {
        let config_timeout = self.sessions.config_timeout();
        // Put there by the port's auth layer; the robot's scope is checked below, once the
        // configuration names it, before any session (or takeover) exists.
        let principal = request
            .extensions()
            .get::<crate::auth::Principal>()
            .cloned()
            .ok_or_else(|| super::auth::status(&crate::auth::AuthError::Missing))?;
        let routed = request.metadata().get(crate::api::ROBOT_ID_HEADER).cloned();
        let mut inbound = request.into_inner();
        let first = tokio::time::timeout(config_timeout, inbound.message())
            .await
            .map_err(|_| {
                invalid(
                    "config",
                    format!(
                        "no SessionConfig within {} ms of opening the stream",
                        config_timeout.as_millis()
                    ),
                )
            })??
            .ok_or_else(|| invalid("config", "the stream closed before its SessionConfig"))?;
        let Some(pb::teleop_request::Msg::Config(config)) = first.msg else {
            return Err(invalid(
                "config",
                "the first message must be a SessionConfig",
            ));
        };
        let request = session_request(config)?;
        check_routing(routed.as_ref(), effective_robot_id(&request))?;
        let guard = authorize(&principal, &request)?;
        let request_take_over = request.take_over;
        let opened: Opened<Status> = self
            .sessions
            .open(request, self.shutdown.clone())
            .await
            .map_err(|e| teleop_status(&e))?;
        let started = pb::TeleopReply {
            msg: Some(pb::teleop_reply::Msg::Started(pb::SessionStarted {
                session_id: opened.session_id.clone(),
                robot: opened.settings.robot.clone(),
                joint_names: opened.joint_names.clone(),
                config: Some(settings_reply(&opened.settings)),
                estopped: opened.estopped,
                period_us: opened.period.as_micros() as u64,
            })),
        };
        let metrics = self.sessions.metrics();
        let robot_id = opened.settings.robot_id.clone();
        principal.audit(
            crate::auth::audit::Event::SessionStart,
            Some(&robot_id),
            &opened.settings.client_id,
        );
        if request_take_over {
            principal.audit(crate::auth::audit::Event::Takeover, Some(&robot_id), "");
        }
        tokio::spawn(read(inbound, opened.handle, metrics.clone(), guard.audit()));
        // The guard (the key's session slot, the end's audit line) lives as long as the
        // replies do.
        let replies = tokio_stream::wrappers::ReceiverStream::new(opened.outputs).map(move |o| {
            let _ = &guard;
            reply(o, &metrics)
        });
        Ok(Response::new(
            futures::stream::once(async move { Ok(started) })
                .chain(replies)
                .boxed(),
        ))
    }
}

/// Checks `teleop:ROBOT_ID` (and `admin` for a takeover) and takes a slot of the key's
/// session limit.
fn authorize(
    principal: &crate::auth::Principal,
    request: &crate::teleop::settings::SessionRequest,
) -> Result<SessionGuard, Status> {
    let robot_id = effective_robot_id(request);
    let refuse = |e: crate::auth::AuthError| super::auth::status(&e);
    principal.require_teleop(robot_id).map_err(refuse)?;
    if request.take_over {
        principal
            .require(&crate::auth::Scope::Admin)
            .map_err(refuse)?;
    }
    Ok(SessionGuard {
        _permit: principal.admit_session().map_err(refuse)?,
        principal: principal.clone(),
        robot_id: robot_id.to_string(),
    })
}

/// The robot a configuration is for: its `robot_id`, or the robot's name when empty.
fn effective_robot_id(request: &SessionRequest) -> &str {
    if request.robot_id.is_empty() {
        &request.robot
    } else {
        &request.robot_id
    }
}

/// A session's hold on its key's session slot; its end is audited when dropped.
struct SessionGuard {
    principal: crate::auth::Principal,
    robot_id: String,
    _permit: crate::auth::limits::Permit,
}

impl SessionGuard {
    /// Who to name in the reader's e-stop and resume lines.
    fn audit(&self) -> (crate::auth::Principal, String) {
        (self.principal.clone(), self.robot_id.clone())
    }
}

impl Drop for SessionGuard {
    fn drop(&mut self) {
        use crate::auth::audit::Event;
        self.principal
            .audit(Event::SessionEnd, Some(&self.robot_id), "");
    }
}

/// Takes messages off the wire as they come: inputs into the mailbox, e-stops straight
/// into the robot's latch, the rest onto the bounded control channel. Ends when the
/// client does, or when the session is gone.
async fn read(
    mut inbound: Streaming<pb::TeleopRequest>,
    handle: Handle<Status>,
    metrics: Arc<crate::metrics::Metrics>,
    (principal, robot_id): (crate::auth::Principal, String),
) {
    use crate::auth::audit::Event;
    use pb::teleop_request::Msg;
    let end = loop {
        let message = tokio::select! {
            m = inbound.message() => m,
            // The session ended (its receiver is gone): stop reading.
            _ = handle.control.closed() => return,
        };
        let message = match message {
            Ok(Some(m)) => m,
            Ok(None) => break None,
            Err(s) => break Some(s),
        };
        let input = match message.msg {
            Some(Msg::Frame(f)) => match f.image.and_then(|i| i.data) {
                Some(pb::image::Data::Encoded(bytes)) => Ok(SessionInput::Encoded {
                    bytes: bytes.into(),
                    capture_us: f.capture_time_us,
                }),
                Some(pb::image::Data::Raw(raw)) => Ok(SessionInput::Raw {
                    width: raw.width,
                    height: raw.height,
                    rgb: raw.rgb,
                    capture_us: f.capture_time_us,
                }),
                None => Err(Control::Rejected(
                    "frame.image: a frame needs an image".to_string(),
                )),
            },
            Some(Msg::Keypoints(k)) => Ok(SessionInput::Keypoints {
                keypoints: convert::keypoints_in(k.keypoints),
                capture_us: k.capture_time_us,
            }),
            Some(Msg::Estop(e)) => {
                // A stop is never refused: one with an oversized reason latches without it
                // and the client is told.
                let checked = check_reason("estop.reason", &e.reason);
                let reason = if checked.is_ok() {
                    e.reason
                } else {
                    String::new()
                };
                principal.audit(Event::EStop, Some(&robot_id), &reason);
                handle
                    .latch
                    .set_by(StopKind::EStop, reason, principal.key_id());
                match checked {
                    Ok(()) => continue,
                    Err(i) => Err(Control::Rejected(format!(
                        "{i}; the e-stop was latched without it"
                    ))),
                }
            }
            Some(Msg::Heartbeat(h)) => Err(Control::Heartbeat(h.client_time_us)),
            Some(Msg::Resume(_)) => {
                let set_by = handle.latch.get().and_then(|s| s.by);
                match principal.may_release(set_by.as_deref(), &robot_id) {
                    Ok(()) => Err(Control::Resume),
                    Err(message) => Err(Control::Rejected(message)),
                }
            }
            Some(Msg::State(s)) => Err(Control::State(state(s))),
            Some(Msg::Config(_)) => Err(Control::Rejected(
                "config: a session is configured once, first".to_string(),
            )),
            None => Err(Control::Rejected("msg: empty message".to_string())),
        };
        match input {
            Ok(input) => {
                let kind = input.kind();
                match handle.put(input) {
                    Ok(true) => metrics.teleop_dropped.with_label_values(&[kind]).inc(),
                    Ok(false) => {}
                    Err(message) => {
                        if handle
                            .control
                            .send(Control::Rejected(message))
                            .await
                            .is_err()
                        {
                            return;
                        }
                    }
                }
            }
            Err(c) => {
                if handle.control.send(c).await.is_err() {
                    return;
                }
            }
        }
    };
    let _ = handle.control.send(Control::Closed(end)).await;
}

fn event(e: &SessionEvent, time_us: u64) -> pb::TeleopReply {
    use pb::session_event::Kind;
    let kind = match e {
        SessionEvent::TrackingLost => Kind::TrackingLost,
        SessionEvent::TrackingFound => Kind::TrackingFound,
        SessionEvent::Watchdog => Kind::Watchdog,
        SessionEvent::EStop { .. } => Kind::Estop,
        SessionEvent::Resumed => Kind::Resumed,
        SessionEvent::Shutdown => Kind::Shutdown,
        SessionEvent::InputRejected { .. } => Kind::InputRejected,
        SessionEvent::TakenOver { .. } => Kind::TakenOver,
        SessionEvent::TrackingError { .. } => Kind::TrackingError,
        SessionEvent::IdleTimeout => Kind::IdleTimeout,
        SessionEvent::Engaged => Kind::Engaged,
        SessionEvent::OperatorAttached { .. } => Kind::OperatorAttached,
        SessionEvent::OperatorDetached { .. } => Kind::OperatorDetached,
    };
    let detail = e.detail();
    pb::TeleopReply {
        msg: Some(pb::teleop_reply::Msg::Event(pb::SessionEvent {
            kind: kind as i32,
            detail,
            time_us,
        })),
    }
}

fn command(step: Step, dropped: u64, metrics: &crate::metrics::Metrics) -> pb::JointCommand {
    let sent = crate::teleop::run::now_us();
    let total = step.received.map(|r| r.elapsed()).unwrap_or_default();
    if step.received.is_some() {
        metrics
            .teleop_latency
            .with_label_values(&[if step.tracked { "true" } else { "false" }])
            .observe(total.as_secs_f64());
    }
    let l = step.latency;
    pb::JointCommand {
        seq: step.seq,
        capture_time_us: step.capture_us,
        received_time_us: step
            .received
            .map(|_| sent.saturating_sub(total.as_micros() as u64))
            .unwrap_or(0),
        sent_time_us: sent,
        execute_at_us: step.execute_at_us,
        positions: step.command.positions,
        velocities: step.command.velocities,
        status: step.command.status,
        latency: Some(pb::Latency {
            queued: l.queued,
            decode: l.decode,
            detect: l.detect,
            landmarks: l.landmarks,
            ik: l.ik,
            retarget: l.retarget,
            total: total.as_secs_f64() * 1e3,
        }),
        tracked: step.tracked,
        dropped_inputs: dropped,
        hand_tracked: step.hand.as_ref().is_some_and(|h| h.1),
        hand: step.hand.as_ref().map(|h| convert::command(&h.0)),
    }
}

fn reply(o: Output<Status>, metrics: &crate::metrics::Metrics) -> Reply {
    use pb::teleop_reply::Msg;
    Ok(pb::TeleopReply {
        msg: Some(match o {
            Output::Step { step, dropped } => Msg::Command(command(*step, dropped, metrics)),
            Output::Event { event: e, time_us } => return Ok(event(&e, time_us)),
            Output::Heartbeat {
                client_time_us,
                server_time_us,
            } => Msg::Heartbeat(pb::HeartbeatAck {
                client_time_us,
                server_time_us,
            }),
            Output::Failed(status) => return Err(status),
        }),
    })
}
