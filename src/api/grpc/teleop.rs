//! The `posebridge.v1.Teleop` bidirectional stream.
//!
//! Two tasks per stream. The reader takes messages off the wire at once: inputs go into a
//! one-slot mailbox (a newer input replaces an unprocessed one, which is counted as
//! dropped), control messages (e-stop, resume, heartbeat) into a channel. The processor
//! runs the session: the newest input, the watchdog tick, control, and shutdown. So a
//! stale frame is never queued, and an e-stop never waits behind frames.

use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use tokio::sync::{mpsc, Notify};
use tokio_stream::wrappers::ReceiverStream;
use tokio_util::sync::CancellationToken;
use tonic::{Request, Response, Status, Streaming};

use super::error::{invalid, status};
use super::{convert, observe, pb};
use crate::engine::{Engine, EngineError};
use crate::robot::retarget::Flag;
use crate::teleop::filter::OneEuroParams;
use crate::teleop::session::{Session, SessionEvent, SessionInput, SessionRequest, Step};

type Reply = Result<pb::TeleopReply, Status>;

pub struct TeleopService {
    engine: Arc<Engine>,
    shutdown: CancellationToken,
    open: Arc<AtomicUsize>,
}

impl TeleopService {
    pub fn new(engine: Arc<Engine>, shutdown: CancellationToken) -> Self {
        Self {
            engine,
            shutdown,
            open: Arc::new(AtomicUsize::new(0)),
        }
    }
}

/// Counts a session in the gauge and against `max_sessions` for as long as it lives.
struct SessionGuard {
    engine: Arc<Engine>,
    open: Arc<AtomicUsize>,
    // Who holds the session (for the audit log) and its slot of the key's session limit.
    principal: crate::auth::Principal,
    robot: String,
    _permit: crate::auth::limits::Permit,
}

impl Drop for SessionGuard {
    fn drop(&mut self) {
        use crate::auth::audit::Event;
        self.principal
            .audit(Event::SessionEnd, Some(&self.robot), "");
        self.open.fetch_sub(1, Ordering::AcqRel);
        self.engine.metrics().teleop_sessions.dec();
    }
}

fn micros(t: SystemTime) -> u64 {
    t.duration_since(UNIX_EPOCH).unwrap_or_default().as_micros() as u64
}

fn now_us() -> u64 {
    micros(SystemTime::now())
}

fn session_request(c: pb::SessionConfig) -> Result<SessionRequest, Status> {
    Ok(SessionRequest {
        robot: c.robot,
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

fn settings_reply(session: &Session) -> pb::SessionConfig {
    let s = session.settings();
    let f = s.filter.unwrap_or_default();
    pb::SessionConfig {
        robot: s.robot.clone(),
        mode: match s.mode {
            crate::robot::retarget::RetargetMode::Joint => pb::RetargetMode::Joint,
            crate::robot::retarget::RetargetMode::Cartesian => pb::RetargetMode::Cartesian,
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
    type StreamStream = ReceiverStream<Reply>;

    async fn stream(
        &self,
        request: Request<Streaming<pb::TeleopRequest>>,
    ) -> Result<Response<Self::StreamStream>, Status> {
        observe(self.engine.metrics(), "Teleop.Stream", self.open(request)).await
    }
}

impl TeleopService {
    /// Reads and checks the configuration, then starts the session's tasks.
    async fn open(
        &self,
        request: Request<Streaming<pb::TeleopRequest>>,
    ) -> Result<Response<ReceiverStream<Reply>>, Status> {
        if !self.engine.is_ready() {
            return Err(status(&EngineError::NotReady));
        }
        let bounds = self.engine.config().teleop.clone();
        // Put there by the port's auth layer; `teleop:ROBOT_ID` is checked below, once the
        // robot is known.
        let principal = request
            .extensions()
            .get::<crate::auth::Principal>()
            .cloned()
            .ok_or_else(|| super::auth::status(&crate::auth::AuthError::Missing))?;
        let mut inbound = request.into_inner();
        let first = tokio::time::timeout(
            Duration::from_millis(bounds.config_timeout_ms),
            inbound.message(),
        )
        .await
        .map_err(|_| {
            invalid(
                "config",
                format!(
                    "no SessionConfig within {} ms of opening the stream",
                    bounds.config_timeout_ms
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
        let settings = session_request(config)?
            .settings(&bounds)
            .map_err(|e| status(&EngineError::InvalidInput(e)))?;
        principal
            .require_teleop(&settings.robot)
            .map_err(|e| super::auth::status(&e))?;
        let permit = principal
            .admit_session()
            .map_err(|e| super::auth::status(&e))?;
        let session = Session::new(self.engine.clone(), settings).map_err(|e| status(&e))?;
        let open = self.open.fetch_add(1, Ordering::AcqRel);
        self.engine.metrics().teleop_sessions.inc();
        let guard = SessionGuard {
            engine: self.engine.clone(),
            open: self.open.clone(),
            robot: session.settings().robot.clone(),
            principal: principal.clone(),
            _permit: permit,
        };
        if open >= bounds.max_sessions {
            return Err(status(&EngineError::InFlightFull {
                limit: bounds.max_sessions,
            }));
        }
        let (tx, rx) = mpsc::channel(64);
        let started = pb::TeleopReply {
            msg: Some(pb::teleop_reply::Msg::Started(pb::SessionStarted {
                session_id: format!("{:016x}", rand_id()),
                robot: session.settings().robot.clone(),
                joint_names: session.joint_names(),
                config: Some(settings_reply(&session)),
            })),
        };
        tx.try_send(Ok(started)).expect("a new channel has room");
        principal.audit(
            crate::auth::audit::Event::SessionStart,
            Some(&session.settings().robot),
            &session.settings().client_id,
        );
        tracing::info!(
            robot = %session.settings().robot,
            client_id = %session.settings().client_id,
            "teleop session started"
        );
        let tick = Duration::from_millis(bounds.tick_ms);
        tokio::spawn(run(
            session,
            inbound,
            tx,
            self.shutdown.clone(),
            tick,
            guard,
        ));
        Ok(Response::new(ReceiverStream::new(rx)))
    }
}

/// A random-enough session id (no extra dependency: time and address entropy).
fn rand_id() -> u64 {
    let t = now_us();
    let a = &t as *const u64 as u64;
    t.wrapping_mul(6364136223846793005) ^ a.rotate_left(17)
}

/// The newest unprocessed input.
#[derive(Default)]
struct Mailbox {
    slot: Mutex<Option<(SessionInput, Instant)>>,
    notify: Notify,
    dropped: AtomicU64,
}

impl Mailbox {
    /// Puts `input` in the slot, replacing (and counting) an unprocessed one.
    fn put(&self, input: SessionInput, engine: &Engine) {
        let kind = input.kind();
        let old = self
            .slot
            .lock()
            .expect("mailbox lock")
            .replace((input, Instant::now()));
        if old.is_some() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            engine
                .metrics()
                .teleop_dropped
                .with_label_values(&[kind])
                .inc();
        }
        self.notify.notify_one();
    }

    fn take(&self) -> Option<(SessionInput, Instant)> {
        self.slot.lock().expect("mailbox lock").take()
    }
}

enum Control {
    EStop(String),
    Resume,
    Heartbeat(u64),
    Rejected(String),
    /// The client closed its side (or the wire failed with this status).
    Closed(Option<Status>),
}

/// Takes messages off the wire as they come.
async fn read(
    mut inbound: Streaming<pb::TeleopRequest>,
    mailbox: Arc<Mailbox>,
    control: mpsc::UnboundedSender<Control>,
    engine: Arc<Engine>,
) {
    use pb::teleop_request::Msg;
    let end = loop {
        let message = match inbound.message().await {
            Ok(Some(m)) => m,
            Ok(None) => break None,
            Err(s) => break Some(s),
        };
        let c = match message.msg {
            Some(Msg::Frame(f)) => match f.image.and_then(|i| i.data) {
                Some(pb::image::Data::Encoded(bytes)) => {
                    let input = SessionInput::Encoded {
                        bytes: bytes.into(),
                        capture_us: f.capture_time_us,
                    };
                    mailbox.put(input, &engine);
                    continue;
                }
                Some(pb::image::Data::Raw(raw)) => {
                    let input = SessionInput::Raw {
                        width: raw.width,
                        height: raw.height,
                        rgb: raw.rgb,
                        capture_us: f.capture_time_us,
                    };
                    mailbox.put(input, &engine);
                    continue;
                }
                None => Control::Rejected("frame.image: a frame needs an image".to_string()),
            },
            Some(Msg::Keypoints(k)) => {
                let input = SessionInput::Keypoints {
                    keypoints: convert::keypoints_in(k.keypoints),
                    capture_us: k.capture_time_us,
                };
                mailbox.put(input, &engine);
                continue;
            }
            Some(Msg::Heartbeat(h)) => Control::Heartbeat(h.client_time_us),
            Some(Msg::Estop(e)) => Control::EStop(e.reason),
            Some(Msg::Resume(_)) => Control::Resume,
            Some(Msg::Config(_)) => {
                Control::Rejected("config: a session is configured once, first".to_string())
            }
            None => Control::Rejected("msg: empty message".to_string()),
        };
        if control.send(c).is_err() {
            return;
        }
    };
    let _ = control.send(Control::Closed(end));
}

fn event(e: &SessionEvent) -> pb::TeleopReply {
    use pb::session_event::Kind;
    let (kind, detail) = match e {
        SessionEvent::TrackingLost => (Kind::TrackingLost, String::new()),
        SessionEvent::TrackingFound => (Kind::TrackingFound, String::new()),
        SessionEvent::Watchdog => (Kind::Watchdog, "no valid input; holding".to_string()),
        SessionEvent::EStop { reason } => (Kind::Estop, reason.clone()),
        SessionEvent::Resumed => (Kind::Resumed, String::new()),
        SessionEvent::Shutdown => (Kind::Shutdown, "server shutting down".to_string()),
        SessionEvent::InputRejected { message } => (Kind::InputRejected, message.clone()),
    };
    pb::TeleopReply {
        msg: Some(pb::teleop_reply::Msg::Event(pb::SessionEvent {
            kind: kind as i32,
            detail,
            time_us: now_us(),
        })),
    }
}

/// Sends one step: its events, then its command. Returns false once the client is gone.
async fn send_step(
    tx: &mpsc::Sender<Reply>,
    engine: &Engine,
    step: Step,
    received: Option<Instant>,
    dropped: u64,
) -> bool {
    for e in &step.events {
        engine
            .metrics()
            .teleop_events
            .with_label_values(&[e.kind()])
            .inc();
        if tx.send(Ok(event(e))).await.is_err() {
            return false;
        }
    }
    let sent = SystemTime::now();
    let total = received.map(|r| r.elapsed()).unwrap_or_default();
    if received.is_some() {
        engine
            .metrics()
            .teleop_latency
            .with_label_values(&[if step.tracked { "true" } else { "false" }])
            .observe(total.as_secs_f64());
    }
    let l = step.latency;
    let command = pb::JointCommand {
        seq: step.seq,
        capture_time_us: step.capture_us,
        received_time_us: received.map(|_| micros(sent - total)).unwrap_or(0),
        sent_time_us: micros(sent),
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
    };
    tx.send(Ok(pb::TeleopReply {
        msg: Some(pb::teleop_reply::Msg::Command(command)),
    }))
    .await
    .is_ok()
}

/// A hold step with `flags` and `events`, or the error as a rejected-input event.
fn hold(session: &mut Session, flags: &[Flag], events: Vec<SessionEvent>) -> Option<Step> {
    match session.hold(Instant::now(), flags) {
        Ok(mut step) => {
            step.events.splice(0..0, events);
            Some(step)
        }
        Err(e) => {
            tracing::error!(error = %e, "teleop hold failed");
            None
        }
    }
}

/// What the processor does next.
enum Flow {
    Send(Box<Step>, Option<Instant>),
    Continue,
    Stop,
}

/// A session's processor and where its replies go.
struct Processor {
    session: Session,
    tx: mpsc::Sender<Reply>,
    engine: Arc<Engine>,
    mailbox: Arc<Mailbox>,
    /// With `max_rate_hz`: no input is processed before this.
    next_allowed: Option<Instant>,
    /// The session's holder, named in the audit log's e-stop and resume lines.
    principal: crate::auth::Principal,
}

impl Processor {
    fn dropped(&self) -> u64 {
        self.mailbox.dropped.load(Ordering::Relaxed)
    }

    /// Sends a bare event; false once the client is gone.
    async fn send_event(&self, e: SessionEvent) -> bool {
        self.engine
            .metrics()
            .teleop_events
            .with_label_values(&[e.kind()])
            .inc();
        self.tx.send(Ok(event(&e))).await.is_ok()
    }

    fn estop(&mut self, reason: String) -> Flow {
        let events = if self.session.estop() {
            vec![SessionEvent::EStop { reason }]
        } else {
            Vec::new()
        };
        match hold(&mut self.session, &[Flag::EStop], events) {
            Some(step) => Flow::Send(Box::new(step), None),
            None => Flow::Continue,
        }
    }

    async fn control(&mut self, c: Option<Control>) -> Flow {
        let alive = match c {
            None | Some(Control::Closed(None)) => false,
            Some(Control::Closed(Some(status))) => {
                let _ = self.tx.send(Err(status)).await;
                false
            }
            Some(Control::EStop(reason)) => {
                let robot = self.session.settings().robot.clone();
                self.principal
                    .audit(crate::auth::audit::Event::EStop, Some(&robot), &reason);
                return self.estop(reason);
            }
            Some(Control::Resume) => {
                let resumed = self.session.resume();
                if resumed {
                    let robot = self.session.settings().robot.clone();
                    self.principal
                        .audit(crate::auth::audit::Event::Resume, Some(&robot), "");
                }
                !resumed || self.send_event(SessionEvent::Resumed).await
            }
            Some(Control::Heartbeat(client_time_us)) => {
                let ack = pb::TeleopReply {
                    msg: Some(pb::teleop_reply::Msg::Heartbeat(pb::HeartbeatAck {
                        client_time_us,
                        server_time_us: now_us(),
                    })),
                };
                self.tx.send(Ok(ack)).await.is_ok()
            }
            Some(Control::Rejected(message)) => {
                self.send_event(SessionEvent::InputRejected { message })
                    .await
            }
        };
        if alive {
            Flow::Continue
        } else {
            Flow::Stop
        }
    }

    async fn input(&mut self) -> Flow {
        let Some((input, received)) = self.mailbox.take() else {
            return Flow::Continue;
        };
        if let Some(interval) = self.session.settings().min_interval {
            self.next_allowed = Some(Instant::now() + interval);
        }
        match self.session.process(input, received).await {
            Ok(step) => Flow::Send(Box::new(step), Some(received)),
            Err(e) => {
                let message = e.to_string();
                if self
                    .send_event(SessionEvent::InputRejected { message })
                    .await
                {
                    Flow::Continue
                } else {
                    Flow::Stop
                }
            }
        }
    }

    fn tick(&mut self) -> Flow {
        let step = if self.session.is_estopped() && self.session.moving() {
            hold(&mut self.session, &[Flag::EStop], Vec::new())
        } else {
            match self.session.watchdog(Instant::now()) {
                Some(Ok(step)) => Some(step),
                Some(Err(e)) => {
                    tracing::error!(error = %e, "teleop watchdog hold failed");
                    None
                }
                None => None,
            }
        };
        step.map_or(Flow::Continue, |s| Flow::Send(Box::new(s), None))
    }
}

/// The session's processor: runs until the client leaves or the server shuts down.
async fn run(
    session: Session,
    inbound: Streaming<pb::TeleopRequest>,
    tx: mpsc::Sender<Reply>,
    shutdown: CancellationToken,
    tick: Duration,
    guard: SessionGuard,
) {
    let engine = guard.engine.clone();
    let mailbox = Arc::new(Mailbox::default());
    let (control_tx, mut control) = mpsc::unbounded_channel();
    let reader = tokio::spawn(read(inbound, mailbox.clone(), control_tx, engine.clone()));
    let mut ticks = tokio::time::interval(tick);
    ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut p = Processor {
        session,
        tx,
        engine,
        mailbox,
        next_allowed: None,
        principal: guard.principal.clone(),
    };
    // A control message read after an input's processing, handled before anything else.
    let mut pending: Option<Control> = None;
    loop {
        let flow = if let Some(c) = pending.take() {
            p.control(Some(c)).await
        } else {
            // Rate-limited: an input waiting for its turn is taken when the turn comes (a
            // newer one may replace it meanwhile).
            let throttle = p
                .next_allowed
                .filter(|t| *t > Instant::now())
                .map(tokio::time::Instant::from_std);
            tokio::select! {
                biased;
                _ = shutdown.cancelled() => {
                    // The final HOLD: decelerate from wherever the robot is.
                    if let Some(step) = hold(&mut p.session, &[], vec![SessionEvent::Shutdown]) {
                        send_step(&p.tx, &p.engine, step, None, p.dropped()).await;
                    }
                    break;
                }
                _ = p.tx.closed() => break,
                c = control.recv() => p.control(c).await,
                _ = p.mailbox.notify.notified(), if throttle.is_none() => p.input().await,
                _ = tokio::time::sleep_until(throttle.unwrap_or_else(tokio::time::Instant::now)),
                    if throttle.is_some() => p.input().await,
                _ = ticks.tick() => p.tick(),
            }
        };
        let (step, received) = match flow {
            Flow::Send(step, received) => (*step, received),
            Flow::Continue => continue,
            Flow::Stop => break,
        };
        // An e-stop that arrived while this input was processed wins over its command.
        let step = match control.try_recv() {
            Ok(Control::EStop(reason)) => match p.estop(reason) {
                Flow::Send(hold, _) => *hold,
                Flow::Continue | Flow::Stop => continue,
            },
            Ok(other) => {
                pending = Some(other);
                step
            }
            Err(_) => step,
        };
        if !send_step(&p.tx, &p.engine, step, received, p.dropped()).await {
            break;
        }
    }
    reader.abort();
    tracing::info!(
        robot = %p.session.settings().robot,
        client_id = %p.session.settings().client_id,
        dropped = p.dropped(),
        "teleop session ended"
    );
    drop(guard);
}
