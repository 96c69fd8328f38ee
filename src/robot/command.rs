//! A robot arm's governed commands: the command and its status flags, what a stateless
//! request says of the previous one, and the robot's governor (its limits, built from
//! home or resumed from a previous command) through which targets become a command.

use serde::{Deserialize, Serialize};

use super::registry::Robot;
use crate::safety::governor::{
    check_state, Governed, Governor, GovernorOptions, Intervention, JointLimits, JointState,
    StateError, StopKind,
};

/// Command-level status flags, beside the governor's per-joint [`Intervention`]s.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Flag {
    /// At least one joint held (its target refused).
    Held,
    /// The arm's bones are far from the person's: not a plausible arm.
    Implausible,
    /// A driving keypoint moved faster than a person can.
    ImplausibleSpeed,
    /// Cartesian target out of reach: the closest pose was commanded.
    Unreachable,
    SingularitySlowdown,
    SingularityStop,
    /// A stream's input stopped for longer than its hold timeout.
    Watchdog,
    /// A stream's emergency stop is latched.
    EStop,
    /// Joint mode: a human angle is ill-defined at this pose (abduction near ±90°, elbow
    /// near straight); the joints it drives are frozen.
    Singularity,
    /// The tool or the elbow is at a keep-out zone's boundary: held there.
    KeepOut,
    /// The commanded state diverged from the measured one beyond `max_tracking_error`.
    TrackingError,
    /// Converging on the operator after a start or resume.
    Engaging,
    /// The driving elbow was filled with an expected error above `ik.max_expected_error_m`:
    /// the joints it drives hold (decelerating) as for low confidence.
    UncertainFill,
    /// The driving arm's labels were exchanged with the other side's in this frame (a
    /// left/right swap, detected and repaired: `ik::sides`): the joints it drives hold
    /// (decelerating) rather than follow a repair that may itself be wrong.
    SideSwapped,
}

impl Flag {
    /// Every flag, for metrics labels.
    pub const ALL: [Flag; 14] = [
        Flag::Held,
        Flag::Implausible,
        Flag::ImplausibleSpeed,
        Flag::Unreachable,
        Flag::SingularitySlowdown,
        Flag::SingularityStop,
        Flag::Watchdog,
        Flag::EStop,
        Flag::Singularity,
        Flag::KeepOut,
        Flag::TrackingError,
        Flag::Engaging,
        Flag::UncertainFill,
        Flag::SideSwapped,
    ];

    /// The label used in responses and metrics.
    pub fn as_str(self) -> &'static str {
        match self {
            Flag::Held => "held",
            Flag::Implausible => "implausible",
            Flag::ImplausibleSpeed => "implausible_speed",
            Flag::Unreachable => "unreachable",
            Flag::SingularitySlowdown => "singularity_slowdown",
            Flag::SingularityStop => "singularity_stop",
            Flag::Watchdog => "watchdog",
            Flag::EStop => "estop",
            Flag::Singularity => "singularity",
            Flag::KeepOut => "keep_out",
            Flag::TrackingError => "tracking_error",
            Flag::Engaging => "engaging",
            Flag::UncertainFill => "uncertain_fill",
            Flag::SideSwapped => "side_swapped",
        }
    }
}

/// A keypoint of the previous frame, for the speed check of stateless requests.
#[derive(Clone, Debug, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct PreviousKeypoint {
    pub name: String,
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

/// The robot's previous command, for stateless requests.
#[derive(Clone, Debug, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct PreviousCommand {
    pub positions: Vec<f64>,
    #[serde(default)]
    pub velocities: Option<Vec<f64>>,
    /// Seconds, on the same clock as the request's `timestamp`.
    pub timestamp: f64,
    /// The previous frame's keypoints (world, metres): a driving joint that moved faster
    /// than a person can since then refuses the frame.
    #[serde(default)]
    pub keypoints: Option<Vec<PreviousKeypoint>>,
}

/// A governed joint command.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Command {
    pub robot: String,
    pub joint_names: Vec<String>,
    /// Radians (metres for prismatic joints).
    pub positions: Vec<f64>,
    pub velocities: Vec<f64>,
    /// `ok`, or every intervention kind and flag that applied.
    pub status: Vec<String>,
    /// Per joint, what limited it.
    pub limited_by: Vec<Vec<Intervention>>,
}

/// Every joint's limits for `robot`, velocity and acceleration scaled by `speed_scale`
/// (a stream's choice, in (0, 1]; anything else counts as 1). Jerk scales with it too, and
/// the stop deceleration does not: a stop brakes as the robot can.
pub fn limits(robot: &Robot, speed_scale: f64) -> Vec<JointLimits> {
    let scale = if speed_scale > 0.0 && speed_scale <= 1.0 {
        speed_scale
    } else {
        1.0
    };
    robot
        .model
        .joints
        .iter()
        .enumerate()
        .map(|(i, j)| JointLimits {
            lower: j.lower,
            upper: j.upper,
            velocity: j.velocity * scale,
            acceleration: robot.config.acceleration[i] * scale,
            jerk: robot.jerk[i] * scale,
            stop_deceleration: robot.stop_deceleration[i],
        })
        .collect()
}

/// The robot's home pose, at rest.
pub fn home(robot: &Robot) -> JointState {
    JointState::at_rest(robot.config.home.clone())
}

/// The one way to build a robot's governor: its limits scaled by `speed_scale` (see
/// [`limits`]), starting at `start` (the measured state, or [`home`] for simulation).
/// Callers validate a client-given `start` with [`check_state`] first.
pub fn governor(robot: &Robot, start: &JointState, speed_scale: f64) -> Governor {
    Governor::new(
        limits(robot, speed_scale),
        GovernorOptions::default(),
        start,
    )
}

/// A stateless request's previous command that cannot be resumed from.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("previous.{0}")]
pub struct PreviousError(#[from] pub StateError);

impl PreviousError {
    /// The JSON path of the offending value (`previous.positions[2]`).
    pub fn field(&self) -> String {
        format!("previous.{}", self.0.field())
    }
}

/// The governor for a stateless request: resuming from `previous` (velocities default to
/// rest), or from home at rest without one. A previous command of the wrong length,
/// non-finite, or outside the joint or velocity limits is an error, never repaired.
pub fn resume(
    robot: &Robot,
    previous: Option<&PreviousCommand>,
) -> Result<Governor, PreviousError> {
    let start = match previous {
        None => home(robot),
        Some(p) => JointState {
            positions: p.positions.clone(),
            velocities: p
                .velocities
                .clone()
                .unwrap_or_else(|| vec![0.0; p.positions.len()]),
        },
    };
    let limits = limits(robot, 1.0);
    check_state(&limits, &start)?;
    Ok(Governor::new(limits, GovernorOptions::default(), &start))
}

/// Holds every joint (each decelerates to rest), with `flags`. With [`Flag::EStop`] or
/// [`Flag::Watchdog`] among them it is a stop: braking at the stop deceleration.
pub fn hold_all(
    robot: &Robot,
    governor: &mut Governor,
    dt: Option<f64>,
    flags: &[Flag],
) -> Command {
    let stop = if flags.contains(&Flag::EStop) {
        Some(StopKind::EStop)
    } else if flags.contains(&Flag::Watchdog) {
        Some(StopKind::Watchdog)
    } else {
        None
    };
    match stop {
        Some(kind) => {
            let out = governor.stop(kind, dt.unwrap_or(0.0));
            let names = robot.model.joints.iter().map(|j| j.name.clone()).collect();
            assemble(&robot.name, names, out, flags)
        }
        None => {
            // No target at all: the same keep-out check as a step towards targets, since
            // a hold still travels while it decelerates.
            let dt = dt.unwrap_or(0.0);
            let (out, zone) = super::keep_out::governed(robot, governor, dt, |g| g.hold(dt));
            finish(robot, out, zone, flags)
        }
    }
}

/// Governs `targets` and assembles the command.
pub(crate) fn govern(
    robot: &Robot,
    governor: &mut Governor,
    targets: &[f64],
    confident: &[bool],
    dt: Option<f64>,
    flags: &[Flag],
) -> Command {
    let (out, zone) =
        super::keep_out::governed_step(robot, governor, targets, confident, dt.unwrap_or(0.0));
    finish(robot, out, zone, flags)
}

/// The command of a governed step, flagged `keep_out` when the zone stopped it.
fn finish(robot: &Robot, out: Governed, zone: bool, flags: &[Flag]) -> Command {
    let mut flags = flags.to_vec();
    if zone {
        flags.push(Flag::KeepOut);
    }
    let names = robot.model.joints.iter().map(|j| j.name.clone()).collect();
    assemble(&robot.name, names, out, &flags)
}

/// A command from a governed step: its status is `ok`, or every intervention and flag.
pub fn assemble(robot: &str, joint_names: Vec<String>, out: Governed, flags: &[Flag]) -> Command {
    let mut status: Vec<String> = Intervention::ALL
        .iter()
        .filter(|k| out.interventions.iter().any(|v| v.contains(k)))
        .map(|k| k.as_str().to_string())
        .collect();
    if out.held.iter().any(|h| *h) {
        status.push(Flag::Held.as_str().to_string());
    }
    status.extend(flags.iter().map(|f| f.as_str().to_string()));
    if status.is_empty() {
        status.push("ok".to_string());
    }
    Command {
        robot: robot.to_string(),
        joint_names,
        positions: out.state.positions,
        velocities: out.state.velocities,
        status,
        limited_by: out.interventions,
    }
}
