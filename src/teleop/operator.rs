//! Operator stations, transport-neutral: a robot's [`Desk`] (in its registry entry) holds
//! at most one attached operator and the tap of the session its controller runs. The
//! operator's inputs go into the session through the desk (newest wins), its e-stop sets
//! the robot's latch directly, its resume goes to the run loop, which applies the same
//! checks as the controller's. The run loop sends the operator its perceived results, the
//! session's events and the controller's state on a bounded channel; an operator that does
//! not read them is detached, never buffered for.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::SystemTime;

use tokio::time::Instant;

use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;

use super::error::{rfc3339, TeleopError};
use super::latch::{Latch, StopKind};
use super::mailbox::Mailbox;
use super::types::{SessionEvent, SessionInput, Step};
use crate::metrics::Metrics;

/// Messages an operator may have unread; beyond it the operator is detached as too slow.
pub const OPERATOR_CAPACITY: usize = 64;
/// Operator requests (resume) waiting for the run loop; beyond it they are refused.
const REQUEST_CAPACITY: usize = 4;
/// The controller's state is repeated at least this often while nothing changes.
pub const STATE_EVERY: std::time::Duration = std::time::Duration::from_secs(1);

/// Who is attached.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct OperatorInfo {
    pub operator_id: String,
    /// The operator's own name (its key id, or what it said in its hello).
    pub client_id: String,
    pub since: SystemTime,
}

impl OperatorInfo {
    /// How events name it.
    pub fn name(&self) -> String {
        format!(
            "operator {} (client {:?})",
            self.operator_id, self.client_id
        )
    }
}

/// The robot's controller as its operator sees it.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize, utoipa::ToSchema)]
pub struct ControllerState {
    /// A controller's session runs.
    pub connected: bool,
    pub client_id: Option<String>,
    /// The controller's robot type and its joints, in command order.
    pub robot: Option<String>,
    pub joint_names: Vec<String>,
    /// The commands follow the operator (the `engaging` flag is off).
    pub engaged: bool,
    pub estopped: bool,
    pub estop_reason: Option<String>,
    /// The commands hold (e-stop, watchdog, tracking error, shutdown).
    pub holding: bool,
    /// The last perceived input showed the operator.
    pub tracking: bool,
    /// Age of the controller's last measured state, ms (`None`: none sent).
    pub state_age_ms: Option<u64>,
}

/// What an operator is sent.
#[derive(Clone, Debug)]
pub enum OperatorOutput {
    /// On attach, on every change, and at least every [`STATE_EVERY`].
    Controller(ControllerState),
    /// The first step built from the operator's input `tag` (or a newer one that replaced it).
    Result { tag: u64, step: Arc<Step> },
    /// Input `tag` (or the request) was refused and changed nothing.
    Rejected { tag: Option<u64>, message: String },
    /// A session event (watchdog, e-stop, resumed, tracking, engaged...).
    Event(SessionEvent),
    /// The controller's session ended; the operator stays attached for the next one.
    ControllerLeft,
    /// Another operator took the robot over; this one is detached.
    TakenOver { by: String },
}

/// What an operator asks the run loop for.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum OperatorRequest {
    Resume,
}

/// Why an operator's input or request was not taken.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    #[error("no controller holds robot {robot_id}; the input drives nothing")]
    NoController { robot_id: String },
    #[error("this operator is no longer attached to robot {robot_id}")]
    Detached { robot_id: String },
    #[error("robot {robot_id}: a resume is already pending")]
    Busy { robot_id: String },
}

/// A request to attach an operator to a robot.
#[derive(Clone, Debug)]
pub struct AttachRequest<'a> {
    pub client_id: &'a str,
    pub take_over: bool,
}

struct Slot {
    attach: u64,
    info: OperatorInfo,
    tx: mpsc::Sender<OperatorOutput>,
    displaced: CancellationToken,
}

struct Tap {
    generation: u64,
    requests: mpsc::Sender<OperatorRequest>,
}

#[derive(Default)]
struct Inner {
    operator: Option<Slot>,
    session: Option<Tap>,
    controller: ControllerState,
    /// When the controller's state was last sent.
    sent: Option<Instant>,
}

/// One robot's operator station slot and its session tap.
pub struct Desk {
    robot_id: String,
    latch: Arc<Latch>,
    allow_takeover: bool,
    metrics: Option<Arc<Metrics>>,
    inner: Mutex<Inner>,
    attached: watch::Sender<Option<OperatorInfo>>,
    inputs: Mailbox<(SessionInput, u64)>,
    next: AtomicU64,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // Plain assignments only under the lock: a panic elsewhere leaves it consistent.
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// A random-enough operator id (time and a counter, as session ids).
fn operator_id(n: u64) -> String {
    let t = super::run::now_us();
    format!(
        "op-{:012x}",
        (t.wrapping_mul(6364136223846793005) ^ n.rotate_left(36)) & 0xffff_ffff_ffff
    )
}

impl Desk {
    /// The desk of robot `robot_id`, whose stop is `latch`.
    pub fn new(
        robot_id: &str,
        latch: Arc<Latch>,
        allow_takeover: bool,
        metrics: Option<Arc<Metrics>>,
    ) -> Self {
        Self {
            robot_id: robot_id.to_string(),
            latch,
            allow_takeover,
            metrics,
            inner: Mutex::default(),
            attached: watch::channel(None).0,
            inputs: Mailbox::default(),
            next: AtomicU64::new(1),
        }
    }

    fn count(&self, attach: &str) {
        if let Some(m) = &self.metrics {
            m.operator_attach.with_label_values(&[attach]).inc();
        }
    }

    fn count_detach(&self, reason: &str) {
        if let Some(m) = &self.metrics {
            m.operator_detach.with_label_values(&[reason]).inc();
        }
    }

    /// Attaches an operator: refused with [`TeleopError::OperatorHeld`] while another is
    /// attached, unless `take_over` is asked and allowed (the other is told and detached).
    pub fn attach(self: &Arc<Self>, r: &AttachRequest<'_>) -> Result<Attached, TeleopError> {
        self.attach_checked(r, false)
    }

    /// As [`Desk::attach`], but only while a controller's session runs: otherwise refused
    /// with [`TeleopError::NoController`], changing nothing (no operator is attached, so
    /// no other operator is blocked by this one).
    pub fn attach_controlled(
        self: &Arc<Self>,
        r: &AttachRequest<'_>,
    ) -> Result<Attached, TeleopError> {
        self.attach_checked(r, true)
    }

    fn attach_checked(
        self: &Arc<Self>,
        r: &AttachRequest<'_>,
        controlled: bool,
    ) -> Result<Attached, TeleopError> {
        let attach = self.next.fetch_add(1, Ordering::Relaxed);
        let (tx, rx) = mpsc::channel(OPERATOR_CAPACITY);
        let info = OperatorInfo {
            operator_id: operator_id(attach),
            client_id: r.client_id.to_string(),
            since: SystemTime::now(),
        };
        let displaced = CancellationToken::new();
        let mut inner = lock(&self.inner);
        // Under the lock the session attaches to: no controller can leave in between.
        if controlled && inner.session.is_none() {
            return Err(TeleopError::NoController {
                robot_id: self.robot_id.clone(),
            });
        }
        let took_over = match inner.operator.take() {
            Some(old) if r.take_over && self.allow_takeover => {
                // Best effort: a full channel is a slow operator, detached all the same.
                let _ = old
                    .tx
                    .try_send(OperatorOutput::TakenOver { by: info.name() });
                old.displaced.cancel();
                self.count_detach("taken_over");
                true
            }
            Some(old) => {
                let e = TeleopError::OperatorHeld {
                    robot_id: self.robot_id.clone(),
                    holder: old.info.client_id.clone(),
                    operator_id: old.info.operator_id.clone(),
                    since: rfc3339(old.info.since),
                    hint: if !self.allow_takeover {
                        " (this server does not allow taking over)"
                    } else {
                        " (set take_over to take it over)"
                    },
                };
                inner.operator = Some(old);
                drop(inner);
                self.count("refused");
                return Err(e);
            }
            None => false,
        };
        // The first thing it reads: where the controller stands.
        let _ = tx.try_send(OperatorOutput::Controller(inner.controller.clone()));
        inner.operator = Some(Slot {
            attach,
            info: info.clone(),
            tx,
            displaced: displaced.clone(),
        });
        // An old operator's last input drives nothing any more.
        self.inputs.take();
        self.attached.send_replace(Some(info.clone()));
        drop(inner);
        self.count(if took_over { "taken_over" } else { "attached" });
        Ok(Attached {
            desk: self.clone(),
            attach,
            info,
            outputs: rx,
            displaced,
        })
    }

    /// Detaches operator `attach` if it still is; `reason` labels the metric.
    fn detach(&self, attach: u64, reason: &str) {
        let mut inner = lock(&self.inner);
        if inner.operator.as_ref().is_some_and(|s| s.attach == attach) {
            inner.operator = None;
            self.inputs.take();
            self.attached.send_replace(None);
            drop(inner);
            self.count_detach(reason);
        }
    }

    fn check(&self, inner: &Inner, attach: u64) -> Result<(), Refusal> {
        if inner.operator.as_ref().is_none_or(|s| s.attach != attach) {
            return Err(Refusal::Detached {
                robot_id: self.robot_id.clone(),
            });
        }
        if inner.session.is_none() {
            return Err(Refusal::NoController {
                robot_id: self.robot_id.clone(),
            });
        }
        Ok(())
    }

    /// The attached operator, if any.
    pub fn operator(&self) -> Option<OperatorInfo> {
        self.attached.borrow().clone()
    }

    /// The controller's state as last published.
    pub fn controller(&self) -> ControllerState {
        lock(&self.inner).controller.clone()
    }

    /// Starts a session's tap: operator inputs and requests reach its loop until the
    /// returned [`Connected`] is dropped.
    pub fn connect(
        self: &Arc<Self>,
        client_id: &str,
        robot: &str,
        joint_names: Vec<String>,
    ) -> Connected {
        let generation = self.next.fetch_add(1, Ordering::Relaxed);
        let (requests, rx) = mpsc::channel(REQUEST_CAPACITY);
        let mut inner = lock(&self.inner);
        inner.session = Some(Tap {
            generation,
            requests,
        });
        inner.controller = ControllerState {
            connected: true,
            client_id: Some(client_id.to_string()),
            robot: Some(robot.to_string()),
            joint_names,
            ..Default::default()
        };
        inner.sent = None;
        drop(inner);
        self.inputs.take();
        Connected {
            desk: self.clone(),
            generation,
            requests: rx,
            attached: self.attached.subscribe(),
        }
    }

    /// Sends the attached operator `o`; an operator whose channel is full is detached.
    pub fn send(&self, o: OperatorOutput) {
        let mut inner = lock(&self.inner);
        self.send_locked(&mut inner, o);
    }

    fn send_locked(&self, inner: &mut Inner, o: OperatorOutput) {
        let Some(slot) = inner.operator.as_ref() else {
            return;
        };
        match slot.tx.try_send(o) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(_)) => {
                tracing::warn!(robot_id = %self.robot_id, operator = %slot.info.operator_id,
                    "operator does not read its results; detached");
                inner.operator = None;
                self.inputs.take();
                self.attached.send_replace(None);
                self.count_detach("slow");
            }
            // Its transport is gone; its handle's drop detaches it.
            Err(mpsc::error::TrySendError::Closed(_)) => {}
        }
    }

    /// Publishes the controller's state as `update` changes it: sent to the operator when
    /// it changed, or when [`STATE_EVERY`] passed since it was last sent.
    pub fn publish(&self, update: impl FnOnce(&mut ControllerState)) {
        let mut inner = lock(&self.inner);
        if inner.operator.is_none() {
            return;
        }
        let mut state = inner.controller.clone();
        update(&mut state);
        let due = inner.sent.is_none_or(|t| t.elapsed() >= STATE_EVERY);
        // The state's age changes every step: alone it is news at the 1 Hz repeat only.
        let mut same_age = state.clone();
        same_age.state_age_ms = inner.controller.state_age_ms;
        if same_age == inner.controller && !due {
            return;
        }
        inner.controller = state.clone();
        inner.sent = Some(Instant::now());
        self.send_locked(&mut inner, OperatorOutput::Controller(state));
    }

    /// The operator input waiting, with its tag and arrival.
    pub fn take_input(&self) -> Option<((SessionInput, u64), tokio::time::Instant)> {
        self.inputs.take()
    }

    /// Resolves once an operator input may be waiting.
    pub async fn input_ready(&self) {
        self.inputs.ready().await
    }

    /// Operator inputs replaced before they were perceived.
    pub fn dropped(&self) -> u64 {
        self.inputs.dropped()
    }
}

/// A session's side of the desk, for as long as its run loop lives.
pub struct Connected {
    desk: Arc<Desk>,
    generation: u64,
    /// Operator requests for the loop.
    pub requests: mpsc::Receiver<OperatorRequest>,
    /// Who is attached; changes wake the loop.
    pub attached: watch::Receiver<Option<OperatorInfo>>,
}

impl Connected {
    /// The robot's desk.
    pub fn desk(&self) -> &Arc<Desk> {
        &self.desk
    }
}

impl Drop for Connected {
    fn drop(&mut self) {
        let desk = &self.desk;
        let mut inner = lock(&desk.inner);
        if inner
            .session
            .as_ref()
            .is_none_or(|t| t.generation != self.generation)
        {
            return;
        }
        inner.session = None;
        inner.controller = ControllerState {
            estopped: desk.latch.get().is_some(),
            estop_reason: desk.latch.get().map(|s| s.reason),
            ..Default::default()
        };
        inner.sent = Some(Instant::now());
        desk.inputs.take();
        // Told at once, not at the next 1 Hz state.
        desk.send_locked(&mut inner, OperatorOutput::ControllerLeft);
        let state = inner.controller.clone();
        desk.send_locked(&mut inner, OperatorOutput::Controller(state));
    }
}

/// An attached operator; dropping it detaches.
pub struct Attached {
    desk: Arc<Desk>,
    attach: u64,
    pub info: OperatorInfo,
    /// What the operator is told; closed when it is detached (taken over, too slow).
    pub outputs: mpsc::Receiver<OperatorOutput>,
    /// Cancelled when another operator takes over.
    pub displaced: CancellationToken,
}

impl Attached {
    /// A cloneable port for this operator's inputs, stops and resumes.
    pub fn port(&self) -> Port {
        Port {
            desk: self.desk.clone(),
            attach: self.attach,
        }
    }
}

impl Drop for Attached {
    fn drop(&mut self) {
        self.desk.detach(self.attach, "left");
    }
}

/// What an attached operator does to its robot.
#[derive(Clone)]
pub struct Port {
    desk: Arc<Desk>,
    attach: u64,
}

impl Port {
    /// The robot's id.
    pub fn robot_id(&self) -> &str {
        &self.desk.robot_id
    }

    /// The controller's state now.
    pub fn controller(&self) -> ControllerState {
        self.desk.controller()
    }

    /// Puts an input in the session (newest wins); returns its tag, which the result
    /// built from it (or from a newer input) carries.
    pub fn submit(&self, input: SessionInput) -> Result<u64, Refusal> {
        let inner = lock(&self.desk.inner);
        self.desk.check(&inner, self.attach)?;
        let tag = self.desk.next.fetch_add(1, Ordering::Relaxed);
        self.desk.inputs.put((input, tag));
        Ok(tag)
    }

    /// Latches the robot's stop at once, whatever else is attached or running. Returns
    /// false when it already was latched (the first reason kept).
    pub fn estop(&self, reason: &str, by: Option<&str>) -> bool {
        self.desk.latch.set_by(StopKind::EStop, reason, by)
    }

    /// The robot's latch, for the transport's checks (who set a stop).
    pub fn latch(&self) -> &Arc<Latch> {
        &self.desk.latch
    }

    /// Asks the session to resume: it re-engages from the measured state, as for the
    /// controller's own resume, and says what happened in events.
    pub fn resume(&self) -> Result<(), Refusal> {
        let inner = lock(&self.desk.inner);
        self.desk.check(&inner, self.attach)?;
        let tap = inner
            .session
            .as_ref()
            .ok_or_else(|| Refusal::NoController {
                robot_id: self.desk.robot_id.clone(),
            })?;
        tap.requests
            .try_send(OperatorRequest::Resume)
            .map_err(|_| Refusal::Busy {
                robot_id: self.desk.robot_id.clone(),
            })
    }
}

#[cfg(test)]
#[path = "operator_tests.rs"]
mod tests;
