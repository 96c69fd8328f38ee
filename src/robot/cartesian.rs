//! Cartesian mode: the scaled wrist (and the hand's orientation) as the tool target of
//! damped-least-squares IK, slowed and stopped near singularities.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::human::torso_frame;
use super::kinematics::{
    condition_number, forward, solve_pose, task_jacobian, Orientation, PoseOptions,
};
use super::mapping::{
    arm_names, driving_confidence, find, hand_names, mapped_targets, v, HumanState,
};
use super::model::RobotModel;
use super::registry::Robot;
use super::retarget::{
    govern, hold_all, Command, Flag, Inputs, MIN_DRIVING_CONFIDENCE, SLOWDOWN_CONDITION,
    STOP_CONDITION,
};
use crate::ik::fill::Joint;
use crate::safety::governor::Governor;

/// Above [`STOP_CONDITION`] the IK joints latch stopped; they follow again once the
/// condition number falls below this (or the target leads away from the singularity).
pub const RELEASE_CONDITION: f64 = 25.0;

/// What of the tool's orientation `model` can follow: all of it with six joints or more;
/// a shorter chain (the SO-101's five, whose roll axis runs through the tool point) follows
/// the position only, its spare joints held to the posture.
pub fn orientation_task(model: &RobotModel) -> Orientation {
    if model.dof() >= 6 {
        Orientation::Full
    } else {
        Orientation::Free
    }
}

/// The condition number of the chain's task Jacobian (position, and the orientation rows
/// scaled by the chain's reach so that metres and radians weigh alike on any size of
/// arm; for a 1 m arm like the UR5e this is MoveIt Servo's unscaled number).
pub fn condition(model: &RobotModel, q: &[f64]) -> f64 {
    let reach: f64 = model
        .joints
        .iter()
        .map(|j| j.origin.translation.vector.norm())
        .sum::<f64>()
        + model.tip.translation.vector.norm();
    task_jacobian(model, q, orientation_task(model), reach.max(1e-3))
        .map(|j| condition_number(&j))
        .unwrap_or(f64::INFINITY)
}

/// The hand's orientation in torso coordinates relative to a neutral hand (pointing
/// forward, index knuckle above the pinky's), when its knuckles are confident.
fn hand_rotation(
    torso: &Matrix3<f64>,
    wrist: &Vector3<f64>,
    index: &Joint,
    pinky: &Joint,
) -> Option<Matrix3<f64>> {
    if driving_confidence(Some(index)).min(driving_confidence(Some(pinky))) < MIN_DRIVING_CONFIDENCE
    {
        return None;
    }
    let (i, p) = (
        torso.transpose() * (v(index) - wrist),
        torso.transpose() * (v(pinky) - wrist),
    );
    let a = (i + p).try_normalize(1e-9)?;
    let b = (i - p - a * (i - p).dot(&a)).try_normalize(1e-9)?;
    let hand = Matrix3::from_columns(&[a, b, a.cross(&b)]);
    let (a0, b0) = (Vector3::new(0.0, 0.0, -1.0), Vector3::new(0.0, -1.0, 0.0));
    let neutral = Matrix3::from_columns(&[a0, b0, a0.cross(&b0)]);
    Some(hand * neutral.transpose())
}

/// Cartesian mode: task-priority DLS IK (warm-started from the last command) puts the IK
/// chain's tip at the scaled wrist and, as far as the arm allows, turns the tool as the hand
/// turned from neutral (the home tool orientation when the hand is not seen); a posture
/// term towards home takes what both leave free. Motion is slowed as the full 6-D
/// Jacobian's condition number rises from 17 and stopped at 30 (latched until below 25),
/// unless it leads away from the singularity. Joints past the IK chain follow their
/// mappings.
pub(crate) fn command(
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
    let (i_name, p_name, _) = hand_names(robot);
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
    let rotation = Matrix3::from_fn(|i, j| c.rotation[i][j]);
    let position = Vector3::from(c.origin) + rotation * rel * c.scale;
    let home = &robot.config.home[..k];
    let Ok(home_tool) = forward(ik_model, home) else {
        return hold_all(robot, governor, inputs.dt, &[]);
    };
    let turn = match (get(i_name), get(p_name)) {
        (Some(i), Some(p)) => hand_rotation(&frame, &v(w), i, p),
        _ => None,
    }
    .map(|r| rotation * r * rotation.transpose())
    .unwrap_or_else(Matrix3::identity);
    let orientation =
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&turn)) * home_tool.rotation;
    let target = Isometry3::from_parts(Translation3::from(position), orientation);
    let options = PoseOptions {
        orientation: orientation_task(ik_model),
        ..PoseOptions::default()
    };
    let Ok(solution) = solve_pose(ik_model, &target, &current[..k], home, &options) else {
        return hold_all(robot, governor, inputs.dt, &[]);
    };
    let mut flags = Vec::new();
    if !solution.reached {
        flags.push(Flag::Unreachable);
    }
    let condition = |q: &[f64]| condition(ik_model, q);
    let (at_target, now) = (condition(&solution.q), condition(&current[..k]));
    let away = at_target < now;
    let latched = governor.frozen().first().copied().unwrap_or(false);
    // The mappings drive the joints past the chain (their latches are the joint mode's;
    // the chain's are this mode's singularity latch, set below).
    let (mut targets, mut ok, _) = mapped_targets(robot, human, governor);
    let mut scale = if away {
        1.0
    } else {
        ((STOP_CONDITION - at_target) / (STOP_CONDITION - SLOWDOWN_CONDITION)).clamp(0.0, 1.0)
    };
    if latched && !away && at_target > RELEASE_CONDITION {
        scale = 0.0;
    }
    for i in 0..k {
        governor.set_frozen(i, scale == 0.0);
    }
    if scale == 0.0 {
        flags.push(Flag::SingularityStop);
    } else if scale < 1.0 {
        flags.push(Flag::SingularitySlowdown);
    }
    let hold = !confident || scale == 0.0;
    for i in 0..k {
        targets[i] = current[i] + (solution.q[i] - current[i]) * scale;
        ok[i] = !hold;
    }
    govern(robot, governor, &targets, &ok, inputs.dt, &flags)
}
