//! A session's controller: the governed half of a step, cheap enough to run every control
//! period. It keeps the operator's last target, the robot's measured state and the
//! commands by execution time; it anchors the governor on the measured state at the start
//! and on every resume, so the first commands start where the robot is and converge on the
//! operator's pose within the limits (flagged `engaging` until they first reach it).

use std::sync::Arc;
use std::time::Instant;

use crate::engine::{Engine, EngineError};
use crate::request::InvalidInput;
use crate::robot::hand::RobotHand;
use crate::robot::registry::Robot;
use crate::robot::retarget::{command as retarget, governor, hold_all, Command, Flag, Inputs};
use crate::safety::governor::{Governor, Intervention, JointState};

use super::perceive::{Arm, Hand, Perceiver, Percept, Tracking};
use super::run::{BoxFuture, Driver};
use super::schedule::Slot;
use super::settings::SessionSettings;
use super::state::{validate, Commanded};
use super::types::{HoldKind, MeasuredState, SessionEvent, SessionInput, Step, StepLatency};

/// What a robot keeps between sessions (in the registry): its robot type and perception.
#[derive(Debug)]
pub struct Kept {
    pub robot: String,
    pub tracking: Tracking,
}

/// A measured state and when it arrived (µs, server clock).
#[derive(Clone, Debug)]
struct Measured {
    state: JointState,
    received_us: u64,
}

/// A session's governed half.
pub struct Controller {
    engine: Arc<Engine>,
    settings: Arc<SessionSettings>,
    robot: Robot,
    governor: Governor,
    hand: Option<(RobotHand, Governor)>,
    target: Option<Arm>,
    hand_target: Option<Hand>,
    measured: Option<Measured>,
    commanded: Commanded,
    engaging: bool,
    max_state_age_us: u64,
}

/// The flags of a hold: e-stop and watchdog brake at the stop deceleration; a tracking
/// error is a latched stop too (released like an e-stop), so it carries both.
fn hold_flags(kind: Option<HoldKind>) -> &'static [Flag] {
    match kind {
        Some(HoldKind::EStop) => &[Flag::EStop],
        Some(HoldKind::TrackingError) => &[Flag::EStop, Flag::TrackingError],
        Some(HoldKind::Watchdog) => &[Flag::Watchdog],
        Some(HoldKind::Shutdown) | None => &[],
    }
}

impl Controller {
    /// A controller for `robot` anchored at `start` (the measured state, or home at rest
    /// for a simulation start, `measured_us` 0 then: never fresh).
    pub fn new(
        engine: Arc<Engine>,
        settings: Arc<SessionSettings>,
        robot: Robot,
        start: &JointState,
        measured_us: Option<u64>,
        max_state_age_ms: u64,
    ) -> Result<Self, EngineError> {
        if settings.mode == crate::robot::retarget::RetargetMode::Cartesian
            && robot.config.cartesian.is_none()
        {
            return Err(EngineError::InvalidInput(InvalidInput {
                field: "config.mode".to_string(),
                message: format!("robot {} has no cartesian mode", robot.name),
            }));
        }
        let hand = match &settings.hand {
            Some(h) => {
                let hand = engine.robot_hand(&h.robot)?.clone();
                let governor = hand.governor();
                Some((hand, governor))
            }
            None => None,
        };
        let governor = governor(&robot, start, settings.speed_scale);
        let mut commanded = Commanded::default();
        commanded.anchor(super::run::now_us(), &start.positions);
        Ok(Self {
            governor,
            hand,
            target: None,
            hand_target: None,
            measured: measured_us.map(|received_us| Measured {
                state: start.clone(),
                received_us,
            }),
            commanded,
            engaging: true,
            max_state_age_us: max_state_age_ms * 1000,
            robot,
            settings,
            engine,
        })
    }

    /// One step of the robot hand, if the session has one.
    fn hand_step(&mut self, dt: f64, hold: Option<HoldKind>) -> Option<(Command, bool)> {
        let (robot, governor) = self.hand.as_mut()?;
        let (side, mode) = self.settings.hand.as_ref().map(|h| (h.side, h.mode))?;
        let flags = hold_flags(hold);
        let (command, tracked) = match (&self.hand_target, hold) {
            (Some(h), None) => (
                crate::robot::hand::hand_command(
                    robot,
                    mode,
                    &h.world,
                    h.score,
                    side,
                    governor,
                    Some(dt),
                ),
                h.tracked,
            ),
            _ => {
                let n = robot.model.dof();
                let out = match hold {
                    Some(HoldKind::EStop | HoldKind::TrackingError) => {
                        governor.stop(crate::safety::governor::StopKind::EStop, dt)
                    }
                    Some(HoldKind::Watchdog) => {
                        governor.stop(crate::safety::governor::StopKind::Watchdog, dt)
                    }
                    Some(HoldKind::Shutdown) | None => {
                        governor.step(&vec![f64::NAN; n], &vec![false; n], dt)
                    }
                };
                let names = robot.model.joints.iter().map(|j| j.name.clone()).collect();
                (
                    crate::robot::retarget::assemble(&robot.name, names, out, flags),
                    false,
                )
            }
        };
        self.engine.count_interventions(&command);
        Some((command, tracked))
    }
}

impl Driver for Controller {
    type Perceiver = Perceiver;
    type Percept = Percept;

    fn perceive(
        mut perceiver: Perceiver,
        input: SessionInput,
        received: tokio::time::Instant,
    ) -> BoxFuture<super::run::Perceived<Self>> {
        Box::pin(async move {
            let r = perceiver
                .perceive(input, received.into_std())
                .await
                .map_err(|e| e.to_string());
            (perceiver, r)
        })
    }

    fn command(&mut self, slot: &Slot, percept: Option<Percept>, hold: Option<HoldKind>) -> Step {
        let t = Instant::now();
        let mut flags: Vec<Flag> = Vec::new();
        let (mut capture_us, mut latency, mut tracked, mut events) =
            (0, StepLatency::default(), false, Vec::new());
        let mut received = None;
        let mut view = None;
        if let Some(p) = percept {
            view = Some(p.view);
            capture_us = p.capture_us;
            received = Some(p.received);
            latency = p.latency;
            tracked = p.tracked;
            events = p.events;
            self.target = match p.arm {
                Some(_) if !p.speed_ok => {
                    flags.push(Flag::ImplausibleSpeed);
                    None
                }
                arm => arm,
            };
            if let Some(hand) = p.hand {
                self.hand_target = hand;
            }
        }
        let dt = Some(slot.dt);
        flags.extend_from_slice(hold_flags(hold));
        let robot = &self.robot;
        let mut command = match (&self.target, hold) {
            (Some(arm), None) => {
                let inputs = Inputs {
                    joints: &arm.joints,
                    previous_joints: None,
                    dt,
                    reference: &arm.reference,
                    max_expected_error_m: self.engine.config().ik.max_expected_error_m,
                };
                retarget(robot, self.settings.mode, &mut self.governor, &inputs)
                    .unwrap_or_else(|| hold_all(robot, &mut self.governor, dt, &flags))
            }
            _ => hold_all(robot, &mut self.governor, dt, &flags),
        };
        if self.engaging {
            let following = hold.is_none() && self.target.is_some();
            let limited = command.limited_by.iter().flatten().any(|i| {
                matches!(
                    i,
                    Intervention::VelocityLimit
                        | Intervention::AccelerationLimit
                        | Intervention::JerkLimit
                )
            });
            if following && !limited {
                self.engaging = false;
                events.push(SessionEvent::Engaged);
            } else {
                command.status.retain(|s| s != "ok");
                command.status.push(Flag::Engaging.as_str().to_string());
            }
        }
        self.engine.count_interventions(&command);
        self.commanded.push(slot.execute_at_us, &command.positions);
        let hand = self.hand_step(slot.dt, hold);
        latency.retarget = t.elapsed().as_secs_f64() * 1e3;
        Step {
            seq: 0,
            execute_at_us: 0,
            capture_us,
            received,
            command,
            hand,
            tracked,
            latency,
            events,
            view,
        }
    }

    fn measured(&mut self, state: MeasuredState, now_us: u64) -> Result<Option<String>, String> {
        let s = validate(&self.robot, &state, "state").map_err(|e| e.to_string())?;
        let at = if state.time_us == 0 {
            now_us
        } else {
            state.time_us
        };
        let limit = self.robot.config.max_tracking_error;
        let diverged = self.commanded.diverged(at, &s.positions, limit);
        self.measured = Some(Measured {
            state: s,
            received_us: now_us,
        });
        Ok(diverged.map(|(i, m, c)| {
            format!(
                "{}: measured {m:.3}, commanded {c:.3} (more than {limit} apart)",
                self.robot.model.joints[i].name
            )
        }))
    }

    fn state_age_us(&self, now_us: u64) -> Option<u64> {
        self.measured
            .as_ref()
            .map(|m| now_us.saturating_sub(m.received_us))
    }

    fn resume(&mut self, now_us: u64) -> Result<(), String> {
        let age = self
            .measured
            .as_ref()
            .map(|m| now_us.saturating_sub(m.received_us));
        let limit = self.max_state_age_us;
        match (&self.measured, age) {
            (Some(m), Some(age)) if age <= limit => {
                self.governor.anchor(&m.state);
                self.commanded.anchor(now_us, &m.state.positions);
                self.engaging = true;
                Ok(())
            }
            (_, age) => Err(format!(
                "resume: needs the robot's measured state (send `state`) at most {} ms old; {}",
                limit / 1000,
                match age {
                    Some(a) => format!("the last is {} ms old", a / 1000),
                    None => "none was sent".to_string(),
                }
            )),
        }
    }
}
