//! Human joints → a governed robot command, in joint-mapping or Cartesian mode.

use serde::{Deserialize, Serialize};

use super::mapping::{arm_names, human_state, mapped_targets, HumanState};
use super::registry::Robot;
use crate::ik::bones::ArmBones;
use crate::ik::fill::Joint;
use crate::safety::governor::{
    check_state, Governed, Governor, GovernorOptions, Intervention, JointLimits, JointState,
    StateError, StopKind,
};
use crate::safety::plausibility::{bones_plausible, speed_plausible};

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
}

impl Flag {
    /// Every flag, for metrics labels.
    pub const ALL: [Flag; 12] = [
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
        }
    }
}

/// A keypoint of the previous frame, for the speed check of stateless requests.
#[derive(Clone, Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PreviousKeypoint {
    pub name: String,
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

/// The robot's previous command, for stateless requests.
#[derive(Clone, Debug, Deserialize, utoipa::ToSchema)]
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
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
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

/// What a command is computed from.
#[derive(Clone, Copy, Debug)]
pub struct Inputs<'a> {
    /// This frame's joints (world keypoints, occluded arm joints filled).
    pub joints: &'a [Joint],
    /// The previous frame's joints, when known, for the speed check.
    pub previous_joints: Option<&'a [Joint]>,
    /// Seconds since the governor's last step; without it nothing moves.
    pub dt: Option<f64>,
    /// The person's bones, for the bone-length check.
    pub reference: &'a ArmBones,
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
    let n = robot.model.dof();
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
        None => govern(
            robot,
            governor,
            &vec![f64::NAN; n],
            &vec![false; n],
            dt,
            flags,
        ),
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

/// Whether the driving arm's measured bones are plausible against `reference` (see
/// [`crate::safety::plausibility::bones_plausible`]).
pub fn plausible(robot: &Robot, joints: &[Joint], reference: &ArmBones) -> bool {
    bones_plausible(arm_names(robot), joints, reference)
}

/// Retargets `inputs` onto `robot` in `mode` and governs the result with `governor`,
/// which carries the last command. A frame whose arm is implausible (bones, speed) holds
/// the robot. `None` when the robot does not offer `mode`.
pub fn command(
    robot: &Robot,
    mode: RetargetMode,
    governor: &mut Governor,
    inputs: &Inputs,
) -> Option<Command> {
    if mode == RetargetMode::Cartesian && robot.config.cartesian.is_none() {
        return None;
    }
    let arm = arm_names(robot);
    if !bones_plausible(arm, inputs.joints, inputs.reference) {
        return Some(hold_all(robot, governor, inputs.dt, &[Flag::Implausible]));
    }
    if let (Some(previous), Some(dt)) = (inputs.previous_joints, inputs.dt) {
        if !speed_plausible(arm, previous, inputs.joints, dt) {
            return Some(hold_all(
                robot,
                governor,
                inputs.dt,
                &[Flag::ImplausibleSpeed],
            ));
        }
    }
    let human = human_state(robot, inputs.joints);
    Some(match mode {
        RetargetMode::Joint => joint_command(robot, governor, &human, inputs.dt),
        RetargetMode::Cartesian => super::cartesian::command(robot, governor, inputs, &human),
    })
}

fn joint_command(
    robot: &Robot,
    governor: &mut Governor,
    human: &HumanState,
    dt: Option<f64>,
) -> Command {
    let (targets, confident, frozen) = mapped_targets(robot, human, governor);
    let (mut out, zone) =
        super::keep_out::governed_step(robot, governor, &targets, &confident, dt.unwrap_or(0.0));
    let mut flags = frozen_flags(&mut out, &frozen);
    if zone {
        flags.push(Flag::KeepOut);
    }
    let names = robot.model.joints.iter().map(|j| j.name.clone()).collect();
    assemble(&robot.name, names, out, &flags)
}

/// Joints frozen at a singularity are held for that reason, not for low confidence:
/// their flag replaces the intervention.
pub(crate) fn frozen_flags(out: &mut Governed, frozen: &[bool]) -> Vec<Flag> {
    for (kinds, _) in out
        .interventions
        .iter_mut()
        .zip(frozen)
        .filter(|(_, f)| **f)
    {
        kinds.retain(|k| *k != Intervention::LowConfidence);
    }
    if frozen.iter().any(|f| *f) {
        vec![Flag::Singularity]
    } else {
        Vec::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ik::fill::JointSource;
    use crate::ik::fill::MEAN_BONES;
    use crate::robot::kinematics::forward;
    use crate::robot::mapping::human_state;
    use crate::robot::registry::RobotRegistry;
    use nalgebra::Vector3;

    fn registry() -> RobotRegistry {
        RobotRegistry::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("robots"))
            .unwrap()
    }

    fn joint(name: &'static str, p: Vector3<f64>) -> Joint {
        Joint {
            name,
            x: p.x as f32,
            y: p.y as f32,
            z: p.z as f32,
            visibility: 0.95,
            source: JointSource::Detected,
            confidence: None,
            clamped: false,
        }
    }

    /// A person facing the camera, right arm reaching with the wrist at `wrist`, thumb and
    /// index `aperture` apart.
    fn person(wrist: Vector3<f64>, aperture: f64) -> Vec<Joint> {
        let shoulder = Vector3::new(-0.2, -0.5, 0.0);
        // The elbow where the bones meet, bent downwards.
        let d = wrist - shoulder;
        let mid = shoulder + d * 0.55;
        let elbow = mid + Vector3::new(0.0, 1.0, 0.0) * 0.3_f64.powi(2).sub_sq(d.norm() * 0.55);
        let hand = (wrist - elbow).normalize();
        vec![
            joint("left_shoulder", Vector3::new(0.2, -0.5, 0.0)),
            joint("right_shoulder", shoulder),
            joint("left_hip", Vector3::new(0.1, 0.0, 0.0)),
            joint("right_hip", Vector3::new(-0.1, 0.0, 0.0)),
            joint("right_elbow", elbow),
            joint("right_wrist", wrist),
            joint(
                "right_index",
                wrist + hand * 0.08 + Vector3::new(0.0, -0.02, 0.0),
            ),
            joint(
                "right_pinky",
                wrist + hand * 0.08 + Vector3::new(0.0, 0.02, 0.0),
            ),
            joint(
                "right_thumb",
                wrist + hand * 0.08 + Vector3::new(0.0, -0.02 - aperture, 0.0),
            ),
        ]
    }

    trait SubSq {
        fn sub_sq(self, b: f64) -> f64;
    }
    impl SubSq for f64 {
        /// √(a − b²), or 0.
        fn sub_sq(self, b: f64) -> f64 {
            (self - b * b).max(0.0).sqrt()
        }
    }

    #[test]
    fn the_so101_tool_point_reaches_the_scaled_wrist_and_the_gripper_follows_the_hand() {
        let reg = registry();
        let robot = reg.get("so101").unwrap();
        let c = robot.config.cartesian.as_ref().unwrap();
        let ik = robot.ik_model.as_ref().unwrap();
        let mut governor = governor(robot, &home(robot), 1.0);
        let wrist = Vector3::new(-0.25, -0.35, -0.4);
        let joints = person(wrist, 0.07);
        let mut last = None;
        for _ in 0..200 {
            let inputs = Inputs {
                joints: &joints,
                previous_joints: Some(&joints),
                dt: Some(1.0 / 30.0),
                reference: &MEAN_BONES,
            };
            last = command(robot, RetargetMode::Cartesian, &mut governor, &inputs);
        }
        let cmd = last.unwrap();
        assert!(
            !cmd.status.iter().any(|s| s == "unreachable"),
            "{:?}",
            cmd.status
        );
        // The torso is axis-aligned here, so the torso frame is the world's.
        let rel = wrist - Vector3::new(-0.2, -0.5, 0.0);
        let r = nalgebra::Matrix3::from_fn(|i, j| c.rotation[i][j]);
        let target = Vector3::from(c.origin) + r * rel * c.scale;
        let tip = forward(ik, &cmd.positions[..5]).unwrap().translation.vector;
        assert!((tip - target).norm() < 0.005, "{tip:?} vs {target:?}");
        // 7 cm aperture → (0.07 − 0.3/17)·17 = 0.89 rad open.
        let open = cmd.positions[5];
        assert!((open - (0.07 * 17.0 - 0.3)).abs() < 0.01, "gripper {open}");
    }

    #[test]
    fn a_keypoint_teleport_holds_the_robot_and_is_flagged() {
        let reg = registry();
        let robot = reg.get("so101").unwrap();
        let mut governor = governor(robot, &home(robot), 1.0);
        let before = person(Vector3::new(-0.25, -0.35, -0.4), 0.05);
        // The whole arm 0.6 m to the side in one frame: no person does that in 33 ms.
        let after: Vec<Joint> = person(Vector3::new(-0.25, -0.35, -0.4), 0.05)
            .into_iter()
            .map(|mut j| {
                if j.name.starts_with("right_") {
                    j.x -= 0.6;
                }
                j
            })
            .collect();
        let inputs = Inputs {
            joints: &after,
            previous_joints: Some(&before),
            dt: Some(1.0 / 30.0),
            reference: &MEAN_BONES,
        };
        let cmd = command(robot, RetargetMode::Joint, &mut governor, &inputs).unwrap();
        assert!(cmd.status.contains(&"implausible_speed".to_string()));
        assert!(cmd.status.contains(&"held".to_string()));
        assert_eq!(
            cmd.positions, robot.config.home,
            "at rest at home, it stays"
        );
    }

    #[test]
    fn wrist_angles_drive_the_wrist_joints() {
        let reg = registry();
        let robot = reg.get("so101").unwrap();
        let mut joints = person(Vector3::new(-0.25, -0.35, -0.4), 0.05);
        let human = human_state(robot, &joints);
        assert!(human.wrist.is_some() && human.grip.is_some());
        // Without the hand's keypoints the wrist joints have no target and hold.
        joints.retain(|j| !j.name.ends_with("_index"));
        let mut g = governor(robot, &home(robot), 1.0);
        let (targets, _, _) = mapped_targets(robot, &human_state(robot, &joints), &mut g);
        assert!(targets[3].is_nan() && targets[4].is_nan() && targets[5].is_nan());
        assert!(targets[..3].iter().all(|t| t.is_finite()));
    }
}
