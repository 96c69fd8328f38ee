//! A session's run loop, transport-neutral. The transport's reader puts inputs in the
//! [`Mailbox`] (newest wins), sets the robot's [`Latch`] on an e-stop (so a stop never
//! waits behind anything), and sends the rest as [`Control`] on a bounded channel; the
//! loop sends [`Output`]s on a bounded channel and ends the session when the client does
//! not read them.
//!
//! The loop perceives one input at a time (the heavy part: decode, landmarks, IK) while
//! the schedule keeps running: every control period exactly one command goes out, built
//! from the newest percept if one arrived, else continuing towards the last target,
//! holding once input is missing for the hold timeout, and holding for a latched stop
//! before anything else. So the robot's command stream is steady whatever the input does.
//! A new percept's command is not held back to its period's boundary: it goes out as soon
//! as the percept is ready, in the slot whose period is running (same execution time).
//! Nothing polls: the loop wakes on an input, a perception done, a control message, a
//! stop, or the next deadline.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use tokio::sync::mpsc;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

use super::latch::{Latch, StopKind, Stopped};
use super::mailbox::Mailbox;
use super::operator::{Connected, Desk, OperatorInfo, OperatorOutput, OperatorRequest};
use super::schedule::{Schedule, Slot};
use super::types::{HoldKind, MeasuredState, SessionEvent, SessionInput, Step};
use crate::metrics::Metrics;

/// A boxed future, as a perception in flight.
pub type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

/// A perception's result, with the perceiver handed back.
pub type Perceived<D> = (
    <D as Driver>::Perceiver,
    Result<<D as Driver>::Percept, String>,
);

/// What the loop drives: perception (moved into a future and back) and the governed
/// command. The real one is [`crate::teleop::session::Controller`]; tests use doubles.
pub trait Driver: Send + 'static {
    /// The state perception needs (tracking, filters), owned by the perception in flight.
    type Perceiver: Send + 'static;
    /// One perceived input: a new target for the governor.
    type Percept: Send + 'static;

    /// Perceives one input; a refusal is the message the client is told.
    fn perceive(
        perceiver: Self::Perceiver,
        input: SessionInput,
        received: Instant,
    ) -> BoxFuture<Perceived<Self>>;

    /// One governed command at `slot`: towards `percept` (a new target) or the last
    /// target, unless `hold` says why to hold instead.
    fn command(
        &mut self,
        slot: &Slot,
        percept: Option<Self::Percept>,
        hold: Option<HoldKind>,
    ) -> Step;

    /// A measured robot state (refused with a message naming the field). `Ok(Some(d))`:
    /// it diverged from the commands (`d` says how), which latches a stop.
    fn measured(&mut self, state: MeasuredState, now_us: u64) -> Result<Option<String>, String>;

    /// Re-engages from the measured state before the latch is released; refused (with
    /// the message) when no fresh measured state is known.
    fn resume(&mut self, now_us: u64) -> Result<(), String>;

    /// How old the last measured state is, µs (`None`: none was sent).
    fn state_age_us(&self, _now_us: u64) -> Option<u64> {
        None
    }
}

/// What the transport's reader passes on, besides inputs and e-stops.
#[derive(Debug)]
pub enum Control<X> {
    Resume,
    Heartbeat(u64),
    State(MeasuredState),
    /// A message that was refused by the transport (the message says why).
    Rejected(String),
    /// The client closed its side (or the wire failed with this error).
    Closed(Option<X>),
}

/// What the loop sends.
#[derive(Debug)]
pub enum Output<X> {
    Step {
        step: Box<Step>,
        /// Inputs dropped so far because newer ones came.
        dropped: u64,
    },
    Event {
        event: SessionEvent,
        time_us: u64,
    },
    Heartbeat {
        client_time_us: u64,
        server_time_us: u64,
    },
    /// The wire failed; passed back so the transport can report it. The session ends.
    Failed(X),
}

/// Why a session ended.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Ended {
    ClientLeft,
    Shutdown,
    TakenOver {
        by: String,
    },
    IdleTimeout,
    /// The client did not read its replies (the outgoing buffer was full).
    SlowReader,
}

/// The loop's timing.
#[derive(Clone, Debug)]
pub struct LoopConfig {
    pub period: Duration,
    pub execute_delay: Duration,
    pub hold_timeout: Duration,
    pub idle_timeout: Duration,
    /// With `max_rate_hz`: the least time between perceptions.
    pub min_interval: Option<Duration>,
}

/// The transport's side of a session.
pub struct Handle<X> {
    pub mailbox: Arc<Mailbox<SessionInput>>,
    pub control: mpsc::Sender<Control<X>>,
    pub latch: Arc<Latch>,
    /// The robot's operator station slot.
    pub desk: Arc<Desk>,
}

impl<X> Handle<X> {
    /// Puts the controller's own input in the mailbox (true: it replaced one), refused
    /// while an operator is attached: one source of motion at a time.
    pub fn put(&self, input: SessionInput) -> Result<bool, String> {
        match self.desk.operator() {
            Some(o) => Err(refused_while_attached(&o)),
            None => Ok(self.mailbox.put(input)),
        }
    }
}

/// Microseconds since the Unix epoch, now.
pub fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap_or_default()
        .as_micros() as u64
}

/// Everything a loop runs on.
pub struct Parts<D: Driver, X> {
    pub driver: D,
    pub perceiver: D::Perceiver,
    pub mailbox: Arc<Mailbox<SessionInput>>,
    pub control: mpsc::Receiver<Control<X>>,
    pub latch: Arc<Latch>,
    pub out: mpsc::Sender<Output<X>>,
    pub shutdown: CancellationToken,
    pub displaced: CancellationToken,
    /// Who took the robot over, asked once `displaced` fires.
    pub displaced_by: Box<dyn Fn() -> String + Send>,
    pub metrics: Arc<Metrics>,
    /// The robot's operator station tap ([`Desk::connect`]).
    pub operator: Connected,
}

enum Perception<D: Driver> {
    Idle(D::Perceiver),
    Busy(BoxFuture<Perceived<D>>),
    /// Only while switching.
    Gone,
}

/// Why the loop stops sending.
struct Stop(Ended);

struct Loop<D: Driver, X> {
    driver: D,
    out: mpsc::Sender<Output<X>>,
    mailbox: Arc<Mailbox<SessionInput>>,
    latch: Arc<Latch>,
    metrics: Arc<Metrics>,
    schedule: Schedule,
    seq: u64,
    /// The newest percept not yet commanded.
    pending: Option<D::Percept>,
    last_valid: Instant,
    watchdog_holding: bool,
    desk: Arc<Desk>,
    /// The operator attached, as last told to the controller.
    operator: Option<OperatorInfo>,
    /// The operator's input in perception, and that of the pending percept.
    busy_tag: Option<u64>,
    pending_tag: Option<u64>,
    /// The last perceived input showed the operator.
    tracking: bool,
}

impl<D: Driver, X> Loop<D, X> {
    fn send(&self, o: Output<X>) -> Result<(), Stop> {
        match self.out.try_send(o) {
            Ok(()) => Ok(()),
            Err(mpsc::error::TrySendError::Full(_)) => Err(Stop(Ended::SlowReader)),
            Err(mpsc::error::TrySendError::Closed(_)) => Err(Stop(Ended::ClientLeft)),
        }
    }

    fn event(&self, event: SessionEvent) -> Result<(), Stop> {
        self.metrics
            .teleop_events
            .with_label_values(&[event.kind()])
            .inc();
        if self.operator.is_some() && for_operator(&event) {
            self.desk.send(OperatorOutput::Event(event.clone()));
        }
        self.send(Output::Event {
            event,
            time_us: now_us(),
        })
    }

    /// When the next command goes out. Without a new percept: at its slot's boundary.
    /// With one: as soon as that slot's period has begun (the previous slot's boundary),
    /// which is at once in practice, so a percept is commanded the moment it is ready
    /// instead of waiting up to a period for the boundary. Each slot still gets exactly
    /// one command with the same execution time, so the governor steps over the same
    /// intervals and the watchdog and holds keep their timing.
    fn command_deadline(&self) -> Instant {
        let due = self.schedule.due();
        match self.pending {
            Some(_) => due.checked_sub(self.schedule.period()).unwrap_or(due),
            None => due,
        }
    }

    fn hold_kind(
        &mut self,
        now: Instant,
        hold_timeout: Duration,
    ) -> Result<Option<HoldKind>, Stop> {
        if let Some(s) = self.latch.get() {
            return Ok(Some(match s.kind {
                StopKind::EStop => HoldKind::EStop,
                StopKind::TrackingError => HoldKind::TrackingError,
            }));
        }
        if self.pending.is_none() && now.saturating_duration_since(self.last_valid) >= hold_timeout
        {
            if !self.watchdog_holding {
                self.watchdog_holding = true;
                self.event(SessionEvent::Watchdog)?;
            }
            return Ok(Some(HoldKind::Watchdog));
        }
        Ok(None)
    }

    /// One command on the schedule.
    fn step(&mut self, now: Instant, hold: Option<HoldKind>) -> Result<(), Stop> {
        let slot = self.schedule.take(now);
        let percept = self.pending.take();
        let tag = percept.as_ref().and(self.pending_tag.take());
        let mut step = self.driver.command(&slot, percept, hold);
        self.seq += 1;
        step.seq = self.seq;
        step.execute_at_us = slot.execute_at_us;
        for e in std::mem::take(&mut step.events) {
            self.event(e)?;
        }
        if let Some(v) = &step.view {
            self.tracking = v.person.is_some() || !v.joints.is_empty();
        }
        let step = Box::new(step);
        if let Some(tag) = tag {
            self.desk.send(OperatorOutput::Result {
                tag,
                step: Arc::new((*step).clone()),
            });
        }
        self.publish(&step, hold);
        self.send(Output::Step {
            step,
            dropped: self.mailbox.dropped() + self.desk.dropped(),
        })
    }

    fn latched(&self, s: &Stopped) -> Result<(), Stop> {
        match s.kind {
            StopKind::EStop => self.event(SessionEvent::EStop {
                reason: s.reason.clone(),
            }),
            StopKind::TrackingError => self.event(SessionEvent::TrackingError {
                detail: s.reason.clone(),
            }),
        }
    }

    /// Re-engages from the measured state and releases the latch (if set), as the
    /// controller's and the operator's resume both do; the inner error is the refusal.
    fn resume(&mut self) -> Result<Result<(), String>, Stop> {
        if self.latch.get().is_none() {
            return Ok(Ok(()));
        }
        match self.driver.resume(now_us()) {
            Ok(()) => {
                self.latch.clear();
                self.event(SessionEvent::Resumed).map(Ok)
            }
            Err(message) => Ok(Err(message)),
        }
    }

    fn control(&mut self, c: Option<Control<X>>) -> Result<(), Stop> {
        match c {
            None | Some(Control::Closed(None)) => Err(Stop(Ended::ClientLeft)),
            Some(Control::Closed(Some(x))) => {
                // Best effort: the client may be gone.
                let _ = self.send(Output::Failed(x));
                Err(Stop(Ended::ClientLeft))
            }
            Some(Control::Resume) => match self.resume()? {
                Ok(()) => Ok(()),
                Err(message) => self.event(SessionEvent::InputRejected { message }),
            },
            Some(Control::Heartbeat(client_time_us)) => self.send(Output::Heartbeat {
                client_time_us,
                server_time_us: now_us(),
            }),
            Some(Control::State(state)) => match self.driver.measured(state, now_us()) {
                Ok(None) => Ok(()),
                Ok(Some(detail)) => {
                    // The latch's watcher reports it (once, whoever set it).
                    self.latch.set(StopKind::TrackingError, detail);
                    Ok(())
                }
                Err(message) => self.event(SessionEvent::InputRejected { message }),
            },
            Some(Control::Rejected(message)) => self.event(SessionEvent::InputRejected { message }),
        }
    }
}

/// Runs a session until the client leaves, the server shuts down, another session takes
/// the robot over, or the session idles out. Returns why, the driver, and the perceiver
/// when no perception was in flight (what the robot keeps for its next session).
pub async fn run<D: Driver, X: Send + 'static>(
    parts: Parts<D, X>,
    config: LoopConfig,
) -> (Ended, D, Option<D::Perceiver>) {
    let Parts {
        driver,
        perceiver,
        mailbox,
        mut control,
        latch,
        out,
        shutdown,
        displaced,
        displaced_by,
        metrics,
        operator,
    } = parts;
    let mut operator = operator;
    let start = Instant::now();
    let schedule = Schedule::new(start, now_us(), config.period, config.execute_delay);
    let mut l = Loop {
        driver,
        out,
        mailbox,
        latch,
        metrics,
        schedule,
        seq: 0,
        pending: None,
        last_valid: start,
        watchdog_holding: false,
        desk: operator.desk().clone(),
        operator: None,
        busy_tag: None,
        pending_tag: None,
        tracking: false,
    };
    let mut watch = l.latch.watch();
    let mut perception: Perception<D> = Perception::Idle(perceiver);
    let mut next_allowed = start;
    // A stop latched before the session began is reported first, then an operator
    // already attached.
    let early = l.latch.get().map_or(Ok(()), |s| l.latched(&s));
    let present = operator.attached.borrow_and_update().clone();
    let early = early.and_then(|()| l.operator_changed(present));
    let ended = match early {
        Err(Stop(e)) => e,
        Ok(()) => loop {
            let due = l.command_deadline();
            let idle_at = l.last_valid + config.idle_timeout;
            let idle = matches!(perception, Perception::Idle(_));
            let throttled = next_allowed > Instant::now();
            let r: Result<(), Stop> = tokio::select! {
                biased;
                _ = shutdown.cancelled() => {
                    let r = l.event(SessionEvent::Shutdown)
                        .and_then(|()| l.step(Instant::now(), Some(HoldKind::Shutdown)));
                    break match r { Ok(()) => Ended::Shutdown, Err(Stop(e)) => e };
                }
                _ = displaced.cancelled() => {
                    let by = displaced_by();
                    let _ = l.event(SessionEvent::TakenOver { by: by.clone() });
                    break Ended::TakenOver { by };
                }
                changed = watch.changed() => match changed {
                    Ok(()) => {
                        let latched = watch.borrow_and_update().clone();
                        latched.map_or(Ok(()), |s| l.latched(&s))
                    }
                    // The registry entry outlives every session; never here.
                    Err(_) => Ok(()),
                },
                _ = tokio::time::sleep_until(due) => {
                    let now = Instant::now();
                    l.hold_kind(now, config.hold_timeout).and_then(|hold| l.step(now, hold))
                }
                c = control.recv() => l.control(c),
                r = operator.requests.recv() => l.operator_request(r),
                changed = operator.attached.changed() => match changed {
                    Ok(()) => {
                        let now = operator.attached.borrow_and_update().clone();
                        l.operator_changed(now)
                    }
                    // The desk outlives every session; never here.
                    Err(_) => Ok(()),
                },
                done = poll_busy(&mut perception) => {
                    let (p, result) = done;
                    perception = Perception::Idle(p);
                    let tag = l.busy_tag.take();
                    match result {
                        Ok(percept) => {
                            l.last_valid = Instant::now();
                            l.watchdog_holding = false;
                            if l.pending.replace(percept).is_some() {
                                l.mailbox.count_drop();
                            }
                            l.pending_tag = tag;
                            Ok(())
                        }
                        Err(message) if tag.is_some() => {
                            l.desk.send(OperatorOutput::Rejected { tag, message });
                            Ok(())
                        }
                        Err(message) => l.event(SessionEvent::InputRejected { message }),
                    }
                }
                // The operator's input first: while one is attached it is the one source.
                _ = l.desk.input_ready(), if idle && !throttled => {
                    if let Some(((input, tag), received)) = l.desk.take_input() {
                        if let Some(interval) = config.min_interval {
                            next_allowed = Instant::now() + interval;
                        }
                        l.busy_tag = Some(tag);
                        perception = match std::mem::replace(&mut perception, Perception::Gone) {
                            Perception::Idle(p) => Perception::Busy(D::perceive(p, input, received)),
                            other => other,
                        };
                    }
                    Ok(())
                }
                _ = l.mailbox.ready(), if idle && !throttled => {
                    match (l.mailbox.take(), &l.operator) {
                        // Put before the operator attached: refused all the same.
                        (Some(_), Some(o)) => {
                            let message = refused_while_attached(o);
                            l.event(SessionEvent::InputRejected { message })
                        }
                        (Some((input, received)), None) => {
                            if let Some(interval) = config.min_interval {
                                next_allowed = Instant::now() + interval;
                            }
                            l.busy_tag = None;
                            perception = match std::mem::replace(&mut perception, Perception::Gone) {
                                Perception::Idle(p) => Perception::Busy(D::perceive(p, input, received)),
                                other => other,
                            };
                            Ok(())
                        }
                        (None, _) => Ok(()),
                    }
                }
                // Rate-limited: wake when the next perception may start (a newer input may
                // replace the waiting one meanwhile).
                _ = tokio::time::sleep_until(next_allowed), if idle && throttled => Ok(()),
                _ = tokio::time::sleep_until(idle_at) => {
                    let _ = l.event(SessionEvent::IdleTimeout);
                    break Ended::IdleTimeout;
                }
            };
            if let Err(Stop(e)) = r {
                break e;
            }
        },
    };
    let perceiver = match perception {
        Perception::Idle(p) => Some(p),
        Perception::Busy(_) | Perception::Gone => None,
    };
    (ended, l.driver, perceiver)
}

/// Resolves when the perception in flight is done; never when idle.
async fn poll_busy<D: Driver>(p: &mut Perception<D>) -> Perceived<D> {
    match p {
        Perception::Busy(f) => f.as_mut().await,
        Perception::Idle(_) | Perception::Gone => std::future::pending().await,
    }
}

#[path = "run_operator.rs"]
mod operator_side;
use operator_side::{for_operator, refused_while_attached};

#[cfg(test)]
#[path = "run_tests.rs"]
mod tests;
