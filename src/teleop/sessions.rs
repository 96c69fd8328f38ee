//! Opening a session, transport-neutral: settings and the measured state checked, the
//! robot claimed in the registry, perception and controller built, the run loop started.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

use super::error::TeleopError;
use super::mailbox::Mailbox;
use super::operator::{AttachRequest, Attached, Desk};
use super::perceive::Perceiver;
use super::registry::{ClaimRequest, Registry};
use super::run::{run, Handle, LoopConfig, Output, Parts};
use super::session::{Controller, Kept};
use super::settings::{SessionRequest, SessionSettings, MAX_REASON};
use super::shard::Shard;
use super::state::validate;
use crate::engine::{Engine, EngineError};
use crate::request::InvalidInput;
use crate::safety::governor::JointState;

/// Control messages a session's reader may have waiting; beyond it the reader waits (and
/// with it the client's stream, by flow control).
pub const CONTROL_CAPACITY: usize = 16;
/// Replies a session may have unread; beyond it the session ends (a client that does not
/// read is not allowed to grow the server's memory).
pub const OUTPUT_CAPACITY: usize = 256;

/// Every session of a server and the robots they drive.
pub struct Sessions {
    engine: Arc<Engine>,
    robots: Registry<Option<Kept>>,
    open: Arc<AtomicUsize>,
    shard: Shard,
}

/// A started session, for its transport.
pub struct Opened<X> {
    pub session_id: String,
    pub settings: Arc<SessionSettings>,
    pub joint_names: Vec<String>,
    /// The robot's stop was latched before this session.
    pub estopped: bool,
    pub period: Duration,
    pub handle: Handle<X>,
    pub outputs: mpsc::Receiver<Output<X>>,
}

/// Counts a session in the gauge and against `max_sessions` for as long as it lives.
struct Counted {
    engine: Arc<Engine>,
    open: Arc<AtomicUsize>,
}

impl Drop for Counted {
    fn drop(&mut self) {
        self.open.fetch_sub(1, Ordering::AcqRel);
        self.engine.metrics().teleop_sessions.dec();
    }
}

fn invalid(field: &str, message: impl Into<String>) -> TeleopError {
    TeleopError::Engine(EngineError::InvalidInput(InvalidInput {
        field: field.to_string(),
        message: message.into(),
    }))
}

/// Refuses a `reason` longer than [`MAX_REASON`] bytes.
pub fn check_reason(field: &str, reason: &str) -> Result<(), InvalidInput> {
    if reason.len() > MAX_REASON {
        return Err(InvalidInput {
            field: field.to_string(),
            message: format!("{} bytes; at most {MAX_REASON}", reason.len()),
        });
    }
    Ok(())
}

/// A random-enough session id (no extra dependency: time and a counter).
fn session_id() -> String {
    static N: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let t = super::run::now_us();
    let n = N.fetch_add(1, Ordering::Relaxed);
    format!(
        "{:016x}",
        t.wrapping_mul(6364136223846793005) ^ n.rotate_left(40)
    )
}

impl Sessions {
    pub fn new(engine: Arc<Engine>) -> Self {
        let t = &engine.config().teleop;
        // A takeover waits this long for the displaced session to let go (it lets go at
        // its next turn of the loop, microseconds unless it is mid-perception).
        let release = Duration::from_millis(engine.config().server.request_timeout_ms + 1_000);
        let shard = engine.config().cluster.shard();
        Self {
            robots: Registry::new(t.max_robots, t.allow_takeover, release)
                .with_metrics(engine.metrics().clone())
                .with_shard(shard),
            open: Arc::new(AtomicUsize::new(0)),
            shard,
            engine,
        }
    }

    /// The server's metrics.
    pub fn metrics(&self) -> Arc<crate::metrics::Metrics> {
        self.engine.metrics().clone()
    }

    /// Which robots this replica owns (`[cluster]`).
    pub fn shard(&self) -> Shard {
        self.shard
    }

    /// How long a new stream has to send its configuration.
    pub fn config_timeout(&self) -> Duration {
        Duration::from_millis(self.engine.config().teleop.config_timeout_ms)
    }

    /// Latches every robot's stop (`StopAll`) on behalf of key `by`; returns their ids.
    pub fn stop_all(&self, reason: &str, by: Option<&str>) -> Result<Vec<String>, InvalidInput> {
        check_reason("reason", reason)?;
        let reason = if reason.is_empty() {
            "stop all"
        } else {
            reason
        };
        let ids = self.robots.stop_all(reason, by);
        tracing::warn!(robots = ?ids, reason, "stop all");
        Ok(ids)
    }

    /// Attaches an operator station to `robot_id` (which no controller need hold yet).
    pub fn attach(
        &self,
        robot_id: &str,
        request: &AttachRequest<'_>,
    ) -> Result<Attached, TeleopError> {
        super::settings::check_robot_id("robot_id", robot_id).map_err(EngineError::from)?;
        let attached = self.robots.desk(robot_id)?.attach(request)?;
        Ok(logged(robot_id, request, attached))
    }

    /// The desk of `robot_id` while a controller holds it: a REST operator's request checks
    /// this before it reads its body (the attach checks again, atomically).
    pub fn controlled_desk(&self, robot_id: &str) -> Result<Arc<Desk>, TeleopError> {
        super::settings::check_robot_id("robot_id", robot_id).map_err(EngineError::from)?;
        let no_controller = || TeleopError::NoController {
            robot_id: robot_id.to_string(),
        };
        let desk = self
            .robots
            .existing_desk(robot_id)?
            .ok_or_else(no_controller)?;
        if desk.controller().connected {
            Ok(desk)
        } else {
            Err(no_controller())
        }
    }

    /// Attaches an operator to `robot_id` only while its controller's session runs
    /// (a REST operator: an input without a controller drives nothing, so the refusal
    /// leaves no attachment and no robot entry behind).
    pub fn attach_controlled(
        &self,
        robot_id: &str,
        request: &AttachRequest<'_>,
    ) -> Result<Attached, TeleopError> {
        let attached = self.controlled_desk(robot_id)?.attach_controlled(request)?;
        Ok(logged(robot_id, request, attached))
    }

    /// Whether this server allows taking a robot over.
    pub fn allows_takeover(&self) -> bool {
        self.engine.config().teleop.allow_takeover
    }

    /// The engine (robots, configuration).
    pub fn engine(&self) -> &Arc<Engine> {
        &self.engine
    }

    /// Opens a session for `request` and starts its run loop.
    pub async fn open<X: Send + std::fmt::Debug + 'static>(
        &self,
        request: SessionRequest,
        shutdown: CancellationToken,
    ) -> Result<Opened<X>, TeleopError> {
        let engine = &self.engine;
        if !engine.is_ready() {
            return Err(EngineError::NotReady.into());
        }
        let bounds = engine.config().teleop.clone();
        let settings = Arc::new(request.settings(&bounds).map_err(EngineError::from)?);
        // First of the checks that need the robot id: a client at the wrong replica is told
        // where to go whatever else is wrong (the registry's claim checks it again).
        self.shard.check(&settings.robot_id)?;
        let robot = engine.robot(&settings.robot)?.clone();
        let (start, measured_us) = match &request.robot_state {
            Some(s) => (
                validate(&robot, s, "config.robot_state").map_err(EngineError::from)?,
                Some(super::run::now_us()),
            ),
            None if bounds.allow_home_start => (
                JointState {
                    positions: robot.config.home.clone(),
                    velocities: vec![0.0; robot.model.dof()],
                },
                None,
            ),
            None => {
                return Err(invalid(
                    "config.robot_state",
                    "required: the robot's measured positions and velocities, so the first \
                     command starts where the robot is",
                ))
            }
        };
        let controller = Controller::new(
            engine.clone(),
            settings.clone(),
            robot.clone(),
            &start,
            measured_us,
            bounds.max_state_age_ms,
        )?;
        let open = self.open.fetch_add(1, Ordering::AcqRel);
        engine.metrics().teleop_sessions.inc();
        let counted = Counted {
            engine: engine.clone(),
            open: self.open.clone(),
        };
        if open >= bounds.max_sessions {
            return Err(TeleopError::TooManySessions {
                limit: bounds.max_sessions,
            });
        }
        let session_id = session_id();
        let mut claim = self
            .robots
            .claim(&ClaimRequest {
                robot_id: &settings.robot_id,
                client_id: &settings.client_id,
                session_id: &session_id,
                take_over: settings.take_over,
            })
            .await?;
        if let Some(k) = claim.kept.as_ref().filter(|k| k.robot != settings.robot) {
            return Err(invalid(
                "config.robot",
                format!(
                    "robot_id {} is a {}, not a {}",
                    settings.robot_id, k.robot, settings.robot
                ),
            ));
        }
        let tracking = claim.kept.take().map(|k| k.tracking).unwrap_or_default();
        let perceiver = Perceiver::new(engine.clone(), settings.clone(), robot.clone(), tracking);
        let latch = claim.latch();
        let desk = claim.desk();
        let joint_names: Vec<String> = robot
            .model
            .joint_names()
            .iter()
            .map(|s| s.to_string())
            .collect();
        let estopped = latch.get().is_some();
        let mailbox = Arc::new(Mailbox::default());
        let (control_tx, control) = mpsc::channel(CONTROL_CAPACITY);
        let (out, outputs) = mpsc::channel(OUTPUT_CAPACITY);
        let period = Duration::from_millis(bounds.tick_ms);
        let config = LoopConfig {
            period,
            execute_delay: Duration::from_millis(bounds.execute_delay_ms),
            hold_timeout: settings.hold_timeout,
            idle_timeout: Duration::from_millis(bounds.idle_timeout_ms),
            min_interval: settings.min_interval,
        };
        let parts = Parts {
            driver: controller,
            perceiver,
            mailbox: mailbox.clone(),
            control,
            latch: latch.clone(),
            out,
            shutdown,
            displaced: claim.displaced.clone(),
            displaced_by: claim.displaced_by_reader(),
            metrics: engine.metrics().clone(),
            operator: desk.connect(&settings.client_id, &settings.robot, joint_names.clone()),
        };
        tracing::info!(
            robot = %settings.robot,
            robot_id = %settings.robot_id,
            client_id = %settings.client_id,
            session_id = %session_id,
            estopped,
            "teleop session started"
        );
        let (id, s) = (session_id.clone(), settings.clone());
        tokio::spawn(async move {
            let (ended, _controller, perceiver) = run(parts, config).await;
            if let Some(p) = perceiver {
                *claim.kept = Some(Kept {
                    robot: s.robot.clone(),
                    tracking: p.tracking,
                });
            }
            tracing::info!(
                robot_id = %s.robot_id,
                client_id = %s.client_id,
                session_id = %id,
                ?ended,
                "teleop session ended"
            );
            drop(claim);
            drop(counted);
        });
        Ok(Opened {
            session_id,
            joint_names,
            settings,
            estopped,
            period,
            handle: Handle {
                mailbox,
                control: control_tx,
                latch,
                desk,
            },
            outputs,
        })
    }
}

/// Logs an operator's attach.
fn logged(robot_id: &str, request: &AttachRequest<'_>, attached: Attached) -> Attached {
    tracing::info!(
        robot_id,
        operator = %attached.info.operator_id,
        client_id = %attached.info.client_id,
        take_over = request.take_over,
        "operator attached"
    );
    attached
}
