//! Human joints → a governed robot command, in joint-mapping or Cartesian mode. The
//! command, its flags and the robot's governor are in [`super::command`].

use serde::{Deserialize, Serialize};

pub(crate) use super::command::govern;
pub use super::command::{
    assemble, governor, hold_all, home, limits, resume, Command, Flag, PreviousCommand,
    PreviousError, PreviousKeypoint,
};
use super::mapping::{arm_names, human_state, mapped_targets, HumanState};
use super::registry::Robot;
use crate::ik::bones::ArmBones;
use crate::ik::fill::{Joint, JointSource};
use crate::safety::governor::{Governed, Governor, Intervention};
use crate::safety::plausibility::{bones_plausible, speed_plausible};

/// Below this driving confidence a robot joint holds. A detected keypoint drives with its
/// visibility, an IK-filled one with its fill confidence, a held one not at all.
pub const MIN_DRIVING_CONFIDENCE: f64 = 0.3;

/// How human motion becomes robot joint targets.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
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

/// `ik.max_expected_error_m`'s default (metres): the configuration and the retargeting
/// benchmark both start from it, so it lives here, below both.
pub const DEFAULT_MAX_EXPECTED_ERROR_M: f32 = 0.1;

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
    /// `ik.max_expected_error_m`: a filled driving elbow expected further off than this
    /// (metres) drives nothing ([`Flag::UncertainFill`]).
    pub max_expected_error_m: f32,
}

/// The driving elbow's index in `joints` when it is a fill whose expected error exceeds
/// `bound`.
///
/// ```
/// use posebridge::ik::fill::{Joint, JointSource};
/// use posebridge::robot::retarget::uncertain_fill;
/// let elbow = |source, expected_error_m| Joint {
///     name: "right_elbow", x: 0.0, y: 0.0, z: 0.0, visibility: 0.1, source,
///     confidence: Some(0.5), clamped: false, expected_error_m, side_swapped: false,
/// };
/// let at = |j: Joint| uncertain_fill(&[j], "right_elbow", 0.1);
/// assert_eq!(at(elbow(JointSource::IkMlp, Some(0.11))), Some(0));
/// assert_eq!(at(elbow(JointSource::IkMlp, Some(0.1))), None); // the bound itself is fine
/// assert_eq!(at(elbow(JointSource::IkGeometric, Some(0.2))), Some(0));
/// assert_eq!(at(elbow(JointSource::Detected, None)), None);
/// ```
pub fn uncertain_fill(joints: &[Joint], elbow: &str, bound: f32) -> Option<usize> {
    joints.iter().position(|j| {
        j.name == elbow
            && matches!(j.source, JointSource::IkMlp | JointSource::IkGeometric)
            && j.expected_error_m.is_some_and(|e| e > bound)
    })
}

/// The landmarks that drive the robot: the arm's shoulder, elbow and wrist, and its hand.
fn driving_names(robot: &Robot) -> [&'static str; 6] {
    let (s, e, w) = arm_names(robot);
    let (i, p, t) = super::mapping::hand_names(robot);
    [s, e, w, i, p, t]
}

/// Whether any landmark that drives the robot came under a repaired label this frame
/// (`Joint::side_swapped`): the arm the robot follows may be the other human arm if the
/// repair was wrong, so the frame drives nothing.
pub fn side_swapped(robot: &Robot, joints: &[Joint]) -> bool {
    let driving = driving_names(robot);
    joints
        .iter()
        .any(|j| j.side_swapped && driving.contains(&j.name))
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
    // An uncertain fill, or an arm whose labels were just repaired, drives nothing: a
    // copy of the frame in which those joints have no confidence, so the joints they
    // drive hold exactly as for a lost joint.
    let gated;
    let uncertain = uncertain_fill(inputs.joints, arm.1, inputs.max_expected_error_m);
    let swapped = side_swapped(robot, inputs.joints);
    let inputs = if uncertain.is_some() || swapped {
        let mut joints = inputs.joints.to_vec();
        if let Some(i) = uncertain {
            joints[i].confidence = Some(0.0);
        }
        if swapped {
            let driving = driving_names(robot);
            for j in joints.iter_mut().filter(|j| driving.contains(&j.name)) {
                j.source = JointSource::Held;
            }
        }
        gated = joints;
        &Inputs {
            joints: &gated,
            ..*inputs
        }
    } else {
        inputs
    };
    let human = human_state(robot, inputs.joints);
    let mut command = match mode {
        RetargetMode::Joint => joint_command(robot, governor, &human, inputs.dt),
        RetargetMode::Cartesian => super::cartesian::command(robot, governor, inputs, &human),
    };
    for (flag, on) in [
        (Flag::UncertainFill, uncertain.is_some()),
        (Flag::SideSwapped, swapped),
    ] {
        if on {
            command.status.retain(|s| s != "ok");
            command.status.push(flag.as_str().to_string());
        }
    }
    Some(command)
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
            expected_error_m: None,
            side_swapped: false,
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
                max_expected_error_m: 0.1,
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
            max_expected_error_m: 0.1,
        };
        let cmd = command(robot, RetargetMode::Joint, &mut governor, &inputs).unwrap();
        assert!(cmd.status.contains(&"implausible_speed".to_string()));
        assert!(cmd.status.contains(&"held".to_string()));
        assert_eq!(
            cmd.positions, robot.config.home,
            "at rest at home, it stays"
        );
    }

    /// The command after one second (30 steps from home) of the same frame.
    fn steady(robot: &Robot, joints: &[Joint]) -> Command {
        let mut g = governor(robot, &home(robot), 1.0);
        let mut last = None;
        for _ in 0..30 {
            let inputs = Inputs {
                joints,
                previous_joints: Some(joints),
                dt: Some(1.0 / 30.0),
                reference: &MEAN_BONES,
                max_expected_error_m: 0.1,
            };
            last = command(robot, RetargetMode::Joint, &mut g, &inputs);
        }
        last.unwrap()
    }

    #[test]
    fn an_uncertain_filled_elbow_holds_the_joints_it_drives_and_is_flagged() {
        let reg = registry();
        let robot = reg.get("so101").unwrap();
        let filled = |expected: f32| -> Vec<Joint> {
            person(Vector3::new(-0.25, -0.35, -0.4), 0.05)
                .into_iter()
                .map(|mut j| {
                    if j.name == "right_elbow" {
                        (j.source, j.visibility) = (JointSource::IkMlp, 0.1);
                        (j.confidence, j.expected_error_m) = (Some(0.6), Some(expected));
                    }
                    j
                })
                .collect()
        };
        let run = |joints: &[Joint]| steady(robot, joints);
        let sure = run(&filled(0.05));
        assert!(
            !sure.status.iter().any(|s| s == "uncertain_fill"),
            "{:?}",
            sure.status
        );
        assert_ne!(
            sure.positions[..3],
            robot.config.home[..3],
            "a sure fill drives"
        );
        let unsure = run(&filled(0.2));
        assert!(
            unsure.status.iter().any(|s| s == "uncertain_fill"),
            "{:?}",
            unsure.status
        );
        assert_eq!(
            unsure.positions[..3],
            robot.config.home[..3],
            "held at rest"
        );
    }

    #[test]
    fn a_repaired_driving_arm_holds_and_is_flagged_the_other_arm_does_not() {
        let reg = registry();
        let robot = reg.get("so101").unwrap();
        let swapped = |name: &str| -> Vec<Joint> {
            let mut joints = person(Vector3::new(-0.25, -0.35, -0.4), 0.05);
            joints.push(joint("left_elbow", Vector3::new(0.22, -0.2, 0.0)));
            for j in joints.iter_mut().filter(|j| j.name == name) {
                j.side_swapped = true;
            }
            joints
        };
        let run = |joints: &[Joint]| steady(robot, joints);
        // so101 follows the right arm.
        let other = run(&swapped("left_elbow"));
        assert!(
            !other.status.iter().any(|s| s == "side_swapped"),
            "{:?}",
            other.status
        );
        assert_ne!(other.positions[..3], robot.config.home[..3], "drives");
        let driving = run(&swapped("right_wrist"));
        assert!(
            driving.status.iter().any(|s| s == "side_swapped"),
            "{:?}",
            driving.status
        );
        assert_eq!(
            driving.positions[..3],
            robot.config.home[..3],
            "held at rest"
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
