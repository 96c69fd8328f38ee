//! Human joints → a governed robot command (joint-mapping mode).

use serde::{Deserialize, Serialize};

use super::human::{arm_angles, torso_frame, ArmAngles, ArmKeypoints};
use super::kinematics::{position_jacobian, solve_position, IkOptions};
use super::registry::{HumanAngle, Robot};
use crate::ik::bones::ArmBones;
use crate::ik::fill::{Joint, JointSource};
use crate::ik::mlp::Side;
use crate::safety::governor::{Governor, GovernorOptions, Intervention, JointLimits, JointState};

/// Below this driving confidence a robot joint holds. A detected keypoint drives with its
/// visibility, an IK-filled one with its fill confidence, a held one not at all.
pub const MIN_DRIVING_CONFIDENCE: f64 = 0.3;

/// How human motion becomes robot joint targets.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum RetargetMode {
    /// Each mapped human angle drives a joint.
    #[default]
    Joint,
    /// The wrist relative to the shoulder, scaled, is the tip target of DLS IK.
    Cartesian,
}

/// MoveIt Servo's singularity thresholds on the Jacobian's condition number.
pub const SLOWDOWN_CONDITION: f64 = 17.0;
pub const STOP_CONDITION: f64 = 30.0;

/// The robot's previous command, for stateless requests.
#[derive(Clone, Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PreviousCommand {
    pub positions: Vec<f64>,
    #[serde(default)]
    pub velocities: Option<Vec<f64>>,
    /// Seconds, on the same clock as the request's `timestamp`.
    pub timestamp: f64,
}

/// A governed joint command.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Command {
    pub robot: String,
    pub joint_names: Vec<String>,
    /// Radians (metres for prismatic joints).
    pub positions: Vec<f64>,
    pub velocities: Vec<f64>,
    /// `ok`, or every intervention kind and `held` that applied to any joint.
    pub status: Vec<String>,
    /// Per joint, what limited it.
    pub limited_by: Vec<Vec<Intervention>>,
}

fn find<'a>(joints: &'a [Joint], name: &str) -> Option<&'a Joint> {
    joints.iter().find(|j| j.name == name)
}

fn driving_confidence(j: Option<&Joint>) -> f64 {
    match j {
        None => 0.0,
        Some(j) => match j.source {
            JointSource::Detected => j.visibility as f64,
            JointSource::IkGeometric | JointSource::IkMlp => j.confidence.unwrap_or(0.0) as f64,
            JointSource::Held => 0.0,
        },
    }
}

fn v(j: &Joint) -> nalgebra::Vector3<f64> {
    nalgebra::Vector3::new(j.x as f64, j.y as f64, j.z as f64)
}

/// The arm angles the robot follows, and the confidence of the joints behind them: upper
/// arm (shoulder, elbow) and forearm (elbow, wrist).
fn human_arm(robot: &Robot, joints: &[Joint]) -> Option<(ArmAngles, f64, f64)> {
    let side: Side = robot.config.arm.into();
    let (s, e, w) = arm_names(robot);
    let get = |n| find(joints, n);
    let (ls, rs, lh, rh) = (
        get("left_shoulder")?,
        get("right_shoulder")?,
        get("left_hip")?,
        get("right_hip")?,
    );
    let (sj, ej, wj) = (get(s)?, get(e)?, get(w)?);
    let k = ArmKeypoints {
        side,
        left_shoulder: v(ls),
        right_shoulder: v(rs),
        left_hip: v(lh),
        right_hip: v(rh),
        shoulder: v(sj),
        elbow: v(ej),
        wrist: v(wj),
    };
    let angles = arm_angles(&k)?;
    let upper = driving_confidence(Some(sj)).min(driving_confidence(Some(ej)));
    let fore = upper.min(driving_confidence(Some(wj)));
    Some((angles, upper, fore))
}

fn governor_for(robot: &Robot, previous: Option<&PreviousCommand>) -> Governor {
    let model = &robot.model;
    let n = model.dof();
    let limits: Vec<JointLimits> = model
        .joints
        .iter()
        .zip(&robot.config.acceleration)
        .map(|(j, &a)| JointLimits {
            lower: j.lower,
            upper: j.upper,
            velocity: j.velocity,
            acceleration: a,
        })
        .collect();
    let start = match previous {
        Some(p) if p.positions.len() == n => JointState {
            positions: p.positions.clone(),
            velocities: p
                .velocities
                .clone()
                .filter(|v| v.len() == n)
                .unwrap_or_else(|| vec![0.0; n]),
        },
        _ => JointState {
            positions: robot.config.home.clone(),
            velocities: vec![0.0; n],
        },
    };
    Governor::resume(limits, GovernorOptions::default(), &start)
}

/// Holds every joint (each decelerates to rest), with `extra` status flags.
fn hold_all(robot: &Robot, governor: Governor, dt: Option<f64>, extra: &[&str]) -> Command {
    let n = robot.model.dof();
    govern(
        robot,
        governor,
        &vec![f64::NAN; n],
        &vec![false; n],
        dt,
        extra,
    )
}

/// The driving arm's shoulder, elbow and wrist landmark names.
fn arm_names(robot: &Robot) -> (&'static str, &'static str, &'static str) {
    match Side::from(robot.config.arm) {
        Side::Left => ("left_shoulder", "left_elbow", "left_wrist"),
        Side::Right => ("right_shoulder", "right_elbow", "right_wrist"),
    }
}

/// Governs `targets` and assembles the command; `extra` status flags are appended.
fn govern(
    robot: &Robot,
    mut governor: Governor,
    targets: &[f64],
    confident: &[bool],
    dt: Option<f64>,
    extra: &[&str],
) -> Command {
    let out = governor.step(targets, confident, dt.unwrap_or(0.0));
    let mut status: Vec<String> = Intervention::ALL
        .iter()
        .filter(|k| out.interventions.iter().any(|v| v.contains(k)))
        .map(|k| k.as_str().to_string())
        .collect();
    if out.held.iter().any(|h| *h) {
        status.push("held".to_string());
    }
    status.extend(extra.iter().map(|s| s.to_string()));
    if status.is_empty() {
        status.push("ok".to_string());
    }
    Command {
        robot: robot.name.clone(),
        joint_names: robot.model.joints.iter().map(|j| j.name.clone()).collect(),
        positions: out.state.positions,
        velocities: out.state.velocities,
        status,
        limited_by: out.interventions,
    }
}

/// A measured bone this far from the reference (as a ratio either way) is not a person's
/// arm: a swapped joint, a depth glitch, another person's hand.
pub const BONE_TOLERANCE: f64 = 1.3;

/// Whether the driving arm's measured bones are within [`BONE_TOLERANCE`] of `reference`.
/// Missing joints are not implausible (they hold by confidence instead).
///
/// ```text
/// measured 0.30 vs reference 0.30 → plausible; 0.39 (×1.3) → plausible; 0.40 → not
/// ```
pub fn plausible(robot: &Robot, joints: &[Joint], reference: &ArmBones) -> bool {
    let (s, e, w) = arm_names(robot);
    let (Some(s), Some(e), Some(w)) = (find(joints, s), find(joints, e), find(joints, w)) else {
        return true;
    };
    let within = |measured: f64, reference: f64| {
        let ratio = measured / reference;
        ratio.is_finite() && (1.0 / BONE_TOLERANCE..=BONE_TOLERANCE).contains(&ratio)
    };
    within((v(e) - v(s)).norm(), reference.upper_arm as f64)
        && within((v(w) - v(e)).norm(), reference.forearm as f64)
}

/// Retargets `joints` onto `robot` in `mode` and governs the result from `previous` (or
/// from home at rest). `dt` is the time since `previous`; without it nothing moves. An arm
/// whose bones are implausible against `reference` holds the robot. `None` when the robot
/// does not offer `mode`.
pub fn command(
    robot: &Robot,
    mode: RetargetMode,
    joints: &[Joint],
    previous: Option<&PreviousCommand>,
    dt: Option<f64>,
    reference: &ArmBones,
) -> Option<Command> {
    if !plausible(robot, joints, reference) {
        if mode == RetargetMode::Cartesian && robot.config.cartesian.is_none() {
            return None;
        }
        return Some(hold_all(
            robot,
            governor_for(robot, previous),
            dt,
            &["implausible"],
        ));
    }
    match mode {
        RetargetMode::Joint => Some(joint_command(robot, joints, previous, dt)),
        RetargetMode::Cartesian => cartesian_command(robot, joints, previous, dt),
    }
}

/// Joint-mapping mode.
pub fn joint_command(
    robot: &Robot,
    joints: &[Joint],
    previous: Option<&PreviousCommand>,
    dt: Option<f64>,
) -> Command {
    let n = robot.model.dof();
    let governor = governor_for(robot, previous);
    let arm = human_arm(robot, joints);
    let mut targets = robot.config.home.clone();
    let mut confident = vec![true; n];
    for (i, mapped) in robot.mapped.iter().enumerate() {
        let Some(k) = *mapped else { continue };
        let m = &robot.config.mapping[k];
        let Some((angles, upper, fore)) = arm else {
            targets[i] = f64::NAN;
            continue;
        };
        let (angle, conf) = match m.angle {
            HumanAngle::Flexion => (angles.flexion, upper),
            HumanAngle::Abduction => (angles.abduction, upper),
            HumanAngle::InternalRotation => (angles.internal_rotation, fore),
            HumanAngle::ElbowFlexion => (angles.elbow_flexion, fore),
        };
        targets[i] = m.offset + m.sign * m.scale * angle;
        confident[i] = conf >= MIN_DRIVING_CONFIDENCE;
    }
    govern(robot, governor, &targets, &confident, dt, &[])
}

/// Cartesian mode: DLS IK (warm-started from the last command) towards the scaled wrist,
/// slowed as the Jacobian's condition number rises from 17 and stopped at 30.
pub fn cartesian_command(
    robot: &Robot,
    joints: &[Joint],
    previous: Option<&PreviousCommand>,
    dt: Option<f64>,
) -> Option<Command> {
    let c = robot.config.cartesian.as_ref()?;
    let governor = governor_for(robot, previous);
    let start = governor.state().positions.clone();
    let n = start.len();
    let (s_name, _, w_name) = arm_names(robot);
    let get = |name| find(joints, name);
    let torso = match (
        get("left_shoulder"),
        get("right_shoulder"),
        get("left_hip"),
        get("right_hip"),
    ) {
        (Some(a), Some(b), Some(c), Some(d)) => torso_frame(&v(a), &v(b), &v(c), &v(d)),
        _ => None,
    };
    let (Some(frame), Some(s), Some(w)) = (torso, get(s_name), get(w_name)) else {
        return Some(hold_all(robot, governor, dt, &[]));
    };
    let confident =
        driving_confidence(Some(s)).min(driving_confidence(Some(w))) >= MIN_DRIVING_CONFIDENCE;
    let rel = frame.transpose() * (v(w) - v(s));
    let rotation = nalgebra::Matrix3::from_fn(|i, j| c.rotation[i][j]);
    let target =
        nalgebra::Point3::from(nalgebra::Vector3::from(c.origin) + rotation * rel * c.scale);
    let Ok(solution) = solve_position(&robot.model, &target, &start, &IkOptions::default()) else {
        return Some(hold_all(robot, governor, dt, &[]));
    };
    let mut extra = Vec::new();
    if !solution.reached {
        extra.push("unreachable");
    }
    let condition = position_jacobian(&robot.model, &solution.q)
        .ok()
        .map(|j| {
            let sv = j.singular_values();
            sv.max() / sv.min().max(1e-12)
        })
        .unwrap_or(f64::INFINITY);
    let scale =
        ((STOP_CONDITION - condition) / (STOP_CONDITION - SLOWDOWN_CONDITION)).clamp(0.0, 1.0);
    if scale < 1.0 {
        extra.push(if scale == 0.0 {
            "singularity_stop"
        } else {
            "singularity_slowdown"
        });
    }
    let targets: Vec<f64> = start
        .iter()
        .zip(&solution.q)
        .map(|(q0, q1)| q0 + (q1 - q0) * scale)
        .collect();
    let hold = !confident || scale == 0.0;
    Some(govern(
        robot,
        governor,
        &targets,
        &vec![!hold; n],
        dt,
        &extra,
    ))
}
