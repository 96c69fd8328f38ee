//! Human joints → a governed robot command, in joint-mapping or Cartesian mode.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::human::{arm_angles, torso_frame, wrist_angles, ArmAngles, ArmKeypoints, HandKeypoints};
use super::kinematics::{position_jacobian, solve_position, IkOptions};
use super::registry::{HumanAngle, Robot};
use crate::ik::bones::ArmBones;
use crate::ik::fill::{Joint, JointSource};
use crate::pose::topology::Side;
use crate::safety::governor::{Governor, GovernorOptions, Intervention, JointLimits, JointState};
use crate::safety::plausibility::{bones_plausible, speed_plausible, ArmNames};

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
}

impl Flag {
    /// Every flag, for metrics labels.
    pub const ALL: [Flag; 8] = [
        Flag::Held,
        Flag::Implausible,
        Flag::ImplausibleSpeed,
        Flag::Unreachable,
        Flag::SingularitySlowdown,
        Flag::SingularityStop,
        Flag::Watchdog,
        Flag::EStop,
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

fn v(j: &Joint) -> Vector3<f64> {
    Vector3::new(j.x as f64, j.y as f64, j.z as f64)
}

/// Every human angle the robot can follow, each with the confidence of its keypoints.
#[derive(Clone, Copy, Debug, Default)]
struct HumanState {
    arm: Option<(ArmAngles, f64, f64)>,
    wrist: Option<(super::human::WristAngles, f64)>,
    grip: Option<(f64, f64)>,
}

impl HumanState {
    fn angle(&self, a: HumanAngle) -> Option<(f64, f64)> {
        let arm = self.arm;
        match a {
            HumanAngle::Flexion => arm.map(|(a, u, _)| (a.flexion, u)),
            HumanAngle::Abduction => arm.map(|(a, u, _)| (a.abduction, u)),
            HumanAngle::InternalRotation => arm.map(|(a, _, f)| (a.internal_rotation, f)),
            HumanAngle::ElbowFlexion => arm.map(|(a, _, f)| (a.elbow_flexion, f)),
            HumanAngle::WristFlexion => self.wrist.map(|(w, c)| (w.flexion, c)),
            HumanAngle::WristDeviation => self.wrist.map(|(w, c)| (w.deviation, c)),
            HumanAngle::WristPronation => self.wrist.map(|(w, c)| (w.pronation, c)),
            HumanAngle::GripAperture => self.grip,
        }
    }
}

/// The driving arm's landmark names.
fn arm_names(robot: &Robot) -> ArmNames {
    match robot.config.arm {
        Side::Left => ("left_shoulder", "left_elbow", "left_wrist"),
        Side::Right => ("right_shoulder", "right_elbow", "right_wrist"),
    }
}

/// The driving hand's index, pinky and thumb landmark names.
fn hand_names(robot: &Robot) -> (&'static str, &'static str, &'static str) {
    match robot.config.arm {
        Side::Left => ("left_index", "left_pinky", "left_thumb"),
        Side::Right => ("right_index", "right_pinky", "right_thumb"),
    }
}

/// The angles the robot follows, and the confidence of the joints behind each: upper arm
/// (shoulder, elbow), forearm (and wrist), hand (and index, pinky), grip (thumb, index).
fn human_state(robot: &Robot, joints: &[Joint]) -> HumanState {
    let get = |n| find(joints, n);
    let (s, e, w) = arm_names(robot);
    let (Some(ls), Some(rs), Some(lh), Some(rh), Some(sj), Some(ej), Some(wj)) = (
        get("left_shoulder"),
        get("right_shoulder"),
        get("left_hip"),
        get("right_hip"),
        get(s),
        get(e),
        get(w),
    ) else {
        return HumanState::default();
    };
    let k = ArmKeypoints {
        side: robot.config.arm,
        left_shoulder: v(ls),
        right_shoulder: v(rs),
        left_hip: v(lh),
        right_hip: v(rh),
        shoulder: v(sj),
        elbow: v(ej),
        wrist: v(wj),
    };
    let Some(angles) = arm_angles(&k) else {
        return HumanState::default();
    };
    let upper = driving_confidence(Some(sj)).min(driving_confidence(Some(ej)));
    let fore = upper.min(driving_confidence(Some(wj)));
    let (i, p, t) = hand_names(robot);
    let wrist = match (get(i), get(p)) {
        (Some(ij), Some(pj)) => wrist_angles(
            &k,
            &angles,
            &HandKeypoints {
                index: v(ij),
                pinky: v(pj),
            },
        )
        .map(|w| {
            let c = fore
                .min(driving_confidence(Some(ij)))
                .min(driving_confidence(Some(pj)));
            (w, c)
        }),
        _ => None,
    };
    let grip = match (get(t), get(i)) {
        (Some(tj), Some(ij)) => Some((
            (v(tj) - v(ij)).norm(),
            driving_confidence(Some(tj)).min(driving_confidence(Some(ij))),
        )),
        _ => None,
    };
    HumanState {
        arm: Some((angles, upper, fore)),
        wrist,
        grip,
    }
}

/// A governor for `robot` resuming from `previous` (or from home at rest).
pub fn governor_for(robot: &Robot, previous: Option<&PreviousCommand>) -> Governor {
    scaled_governor_for(robot, previous, 1.0)
}

/// [`governor_for`] with every velocity and acceleration limit scaled by `speed_scale`
/// (a stream's choice, in (0, 1]; anything else counts as 1).
pub fn scaled_governor_for(
    robot: &Robot,
    previous: Option<&PreviousCommand>,
    speed_scale: f64,
) -> Governor {
    let scale = if speed_scale > 0.0 && speed_scale <= 1.0 {
        speed_scale
    } else {
        1.0
    };
    let model = &robot.model;
    let n = model.dof();
    let limits: Vec<JointLimits> = model
        .joints
        .iter()
        .zip(&robot.config.acceleration)
        .map(|(j, &a)| JointLimits {
            lower: j.lower,
            upper: j.upper,
            velocity: j.velocity * scale,
            acceleration: a * scale,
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

/// Holds every joint (each decelerates to rest), with `flags`.
pub fn hold_all(
    robot: &Robot,
    governor: &mut Governor,
    dt: Option<f64>,
    flags: &[Flag],
) -> Command {
    let n = robot.model.dof();
    govern(
        robot,
        governor,
        &vec![f64::NAN; n],
        &vec![false; n],
        dt,
        flags,
    )
}

/// Governs `targets` and assembles the command.
fn govern(
    robot: &Robot,
    governor: &mut Governor,
    targets: &[f64],
    confident: &[bool],
    dt: Option<f64>,
    flags: &[Flag],
) -> Command {
    let out = governor.step(targets, confident, dt.unwrap_or(0.0));
    let names = robot.model.joints.iter().map(|j| j.name.clone()).collect();
    assemble(&robot.name, names, out, flags)
}

/// A command from a governed step: its status is `ok`, or every intervention and flag.
pub fn assemble(
    robot: &str,
    joint_names: Vec<String>,
    out: crate::safety::governor::Governed,
    flags: &[Flag],
) -> Command {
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
        RetargetMode::Cartesian => cartesian_command(robot, governor, inputs, &human),
    })
}

/// Each mapped joint's target and whether it is confident; unmapped joints keep `home`.
fn mapped_targets(robot: &Robot, human: &HumanState) -> (Vec<f64>, Vec<bool>) {
    let mut targets = robot.config.home.clone();
    let mut confident = vec![true; targets.len()];
    for (i, mapped) in robot.mapped.iter().enumerate() {
        let Some(k) = *mapped else { continue };
        let m = &robot.config.mapping[k];
        match human.angle(m.angle) {
            Some((angle, conf)) => {
                targets[i] = m.offset + m.sign * m.scale * angle;
                confident[i] = conf >= MIN_DRIVING_CONFIDENCE;
            }
            None => targets[i] = f64::NAN,
        }
    }
    (targets, confident)
}

fn joint_command(
    robot: &Robot,
    governor: &mut Governor,
    human: &HumanState,
    dt: Option<f64>,
) -> Command {
    let (targets, confident) = mapped_targets(robot, human);
    govern(robot, governor, &targets, &confident, dt, &[])
}

/// Cartesian mode: DLS IK (warm-started from the last command) puts the IK chain's tip at
/// the scaled wrist, slowed as the Jacobian's condition number rises from 17 and stopped at
/// 30. Joints past the IK chain (a gripper) follow their mappings.
fn cartesian_command(
    robot: &Robot,
    governor: &mut Governor,
    inputs: &Inputs,
    human: &HumanState,
) -> Command {
    let (Some(c), Some(ik_model)) = (&robot.config.cartesian, &robot.ik_model) else {
        return hold_all(robot, governor, inputs.dt, &[]);
    };
    let joints = inputs.joints;
    let current = governor.state().positions.clone();
    let k = ik_model.dof();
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
        return hold_all(robot, governor, inputs.dt, &[]);
    };
    let confident =
        driving_confidence(Some(s)).min(driving_confidence(Some(w))) >= MIN_DRIVING_CONFIDENCE;
    let rel = frame.transpose() * (v(w) - v(s));
    let rotation = nalgebra::Matrix3::from_fn(|i, j| c.rotation[i][j]);
    let target = nalgebra::Point3::from(Vector3::from(c.origin) + rotation * rel * c.scale);
    let Ok(solution) = solve_position(ik_model, &target, &current[..k], &IkOptions::default())
    else {
        return hold_all(robot, governor, inputs.dt, &[]);
    };
    let mut flags = Vec::new();
    if !solution.reached {
        flags.push(Flag::Unreachable);
    }
    let condition = position_jacobian(ik_model, &solution.q)
        .ok()
        .map(|j| {
            let sv = j.singular_values();
            sv.max() / sv.min().max(1e-12)
        })
        .unwrap_or(f64::INFINITY);
    let scale =
        ((STOP_CONDITION - condition) / (STOP_CONDITION - SLOWDOWN_CONDITION)).clamp(0.0, 1.0);
    if scale < 1.0 {
        flags.push(if scale == 0.0 {
            Flag::SingularityStop
        } else {
            Flag::SingularitySlowdown
        });
    }
    let hold = !confident || scale == 0.0;
    let (mut targets, mut ok) = mapped_targets(robot, human);
    for i in 0..k {
        targets[i] = current[i] + (solution.q[i] - current[i]) * scale;
        ok[i] = !hold;
    }
    govern(robot, governor, &targets, &ok, inputs.dt, &flags)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ik::fill::MEAN_BONES;
    use crate::robot::kinematics::forward;
    use crate::robot::registry::RobotRegistry;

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
        let mut governor = governor_for(robot, None);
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
        let mut governor = governor_for(robot, None);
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
        let (targets, _) = mapped_targets(robot, &human_state(robot, &joints));
        assert!(targets[3].is_nan() && targets[4].is_nan() && targets[5].is_nan());
        assert!(targets[..3].iter().all(|t| t.is_finite()));
    }
}
