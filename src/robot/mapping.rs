//! From keypoints to mapped joint targets: the human angles with their confidence and
//! definedness, unwrapped onto the robot's range, ill-defined ones frozen.

use nalgebra::Vector3;

use super::human::{
    arm_angles, wrist_angles, ArmAngles, ArmKeypoints, HandKeypoints, WristAngles, SINGULAR_ENTER,
    SINGULAR_EXIT,
};
use super::registry::{HumanAngle, Robot};
use crate::ik::fill::{Joint, JointSource};
use crate::pose::topology::Side;
use crate::safety::governor::Governor;
use crate::safety::plausibility::ArmNames;

pub(crate) fn find<'a>(joints: &'a [Joint], name: &str) -> Option<&'a Joint> {
    joints.iter().find(|j| j.name == name)
}

pub(crate) fn driving_confidence(j: Option<&Joint>) -> f64 {
    match j {
        None => 0.0,
        Some(j) => match j.source {
            JointSource::Detected => j.visibility as f64,
            JointSource::IkGeometric | JointSource::IkMlp => j.confidence.unwrap_or(0.0) as f64,
            JointSource::Held => 0.0,
        },
    }
}

pub(crate) fn v(j: &Joint) -> Vector3<f64> {
    Vector3::new(j.x as f64, j.y as f64, j.z as f64)
}

/// Every human angle the robot can follow, each with the confidence of its keypoints.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct HumanState {
    pub(crate) arm: Option<(ArmAngles, f64, f64)>,
    pub(crate) wrist: Option<(WristAngles, f64)>,
    pub(crate) grip: Option<(f64, f64)>,
}

impl HumanState {
    /// The angle, the confidence of its keypoints, and how well it is defined at this
    /// pose (1 well away from any singularity, 0 at one).
    pub(crate) fn angle(&self, a: HumanAngle) -> Option<(f64, f64, f64)> {
        let arm = self.arm;
        let rot = |a: &ArmAngles| a.rotation_definedness();
        let wrist = |f: fn(&WristAngles) -> f64, extra: fn(&WristAngles) -> f64| match (
            self.arm, self.wrist,
        ) {
            (Some((a, _, _)), Some((w, c))) => Some((f(&w), c, rot(&a).min(extra(&w)))),
            _ => None,
        };
        match a {
            HumanAngle::Flexion => arm.map(|(a, u, _)| (a.flexion, u, a.flexion_definedness())),
            HumanAngle::Abduction => arm.map(|(a, u, _)| (a.abduction, u, 1.0)),
            HumanAngle::InternalRotation => arm.map(|(a, _, f)| (a.internal_rotation, f, rot(&a))),
            HumanAngle::ElbowFlexion => arm.map(|(a, _, f)| (a.elbow_flexion, f, 1.0)),
            HumanAngle::WristFlexion => wrist(|w| w.flexion, |_| 1.0),
            HumanAngle::WristDeviation => wrist(|w| w.deviation, |_| 1.0),
            HumanAngle::WristPronation => wrist(|w| w.pronation, |w| w.pronation_definedness()),
            HumanAngle::GripAperture => self.grip.map(|(g, c)| (g, c, 1.0)),
        }
    }
}

/// The driving arm's landmark names.
pub(crate) fn arm_names(robot: &Robot) -> ArmNames {
    match robot.config.arm {
        Side::Left => ("left_shoulder", "left_elbow", "left_wrist"),
        Side::Right => ("right_shoulder", "right_elbow", "right_wrist"),
    }
}

/// The driving hand's index, pinky and thumb landmark names.
pub(crate) fn hand_names(robot: &Robot) -> (&'static str, &'static str, &'static str) {
    match robot.config.arm {
        Side::Left => ("left_index", "left_pinky", "left_thumb"),
        Side::Right => ("right_index", "right_pinky", "right_thumb"),
    }
}

/// The angles the robot follows, and the confidence of the joints behind each: upper arm
/// (shoulder, elbow), forearm (and wrist), hand (and index, pinky), grip (thumb, index).
pub(crate) fn human_state(robot: &Robot, joints: &[Joint]) -> HumanState {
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

/// The equivalent of a periodic mapping's target nearest `current`: the human angle plus
/// any whole turn is the same pose, so the robot never swings by `2π · scale` when an
/// atan2 crosses its branch cut. Beyond a limit the governor holds it at the limit.
///
/// ```
/// use posebridge::robot::mapping::nearest_equivalent;
/// use std::f64::consts::PI;
/// // wrist_1 = −π/2 + 0.5 · ρ: ρ crossing from 3.1 to −3.1 stays near the last command.
/// let t = nearest_equivalent(-PI / 2.0, 1.0, 0.5, -3.1, -PI / 2.0 + 0.5 * 3.1);
/// assert!((t - (-PI / 2.0 + 0.5 * (2.0 * PI - 3.1))).abs() < 1e-12);
/// assert_eq!(nearest_equivalent(0.0, 1.0, 1.0, 0.3, 0.0), 0.3);
/// ```
pub fn nearest_equivalent(offset: f64, sign: f64, scale: f64, angle: f64, current: f64) -> f64 {
    let base = offset + sign * scale * angle;
    let period = (std::f64::consts::TAU * scale).abs();
    if !(period > 0.0 && current.is_finite() && base.is_finite()) {
        return base;
    }
    base + ((current - base) / period).round() * period
}

/// Mapped joint targets and confidence (unmapped joints keep `home`), and whether a
/// singular human angle froze any joint. Periodic angles are unwrapped towards the
/// governor's last command; a joint whose angle's definedness falls below
/// [`SINGULAR_ENTER`] is frozen (not confident) until it rises above [`SINGULAR_EXIT`],
/// the latch kept in the governor.
pub(crate) fn mapped_targets(
    robot: &Robot,
    human: &HumanState,
    governor: &mut Governor,
) -> (Vec<f64>, Vec<bool>, Vec<bool>) {
    let mut targets = robot.config.home.clone();
    let mut confident = vec![true; targets.len()];
    let mut frozen = vec![false; targets.len()];
    for (i, mapped) in robot.mapped.iter().enumerate() {
        let Some(k) = *mapped else { continue };
        let m = &robot.config.mapping[k];
        match human.angle(m.angle) {
            Some((angle, conf, defined)) => {
                let current = governor
                    .state()
                    .positions
                    .get(i)
                    .copied()
                    .unwrap_or(f64::NAN);
                targets[i] = if m.angle.is_periodic() {
                    nearest_equivalent(m.offset, m.sign, m.scale, angle, current)
                } else {
                    m.offset + m.sign * m.scale * angle
                };
                let was = governor.frozen().get(i).copied().unwrap_or(false);
                let freeze = if was {
                    defined < SINGULAR_EXIT
                } else {
                    defined < SINGULAR_ENTER
                };
                governor.set_frozen(i, freeze);
                frozen[i] = freeze;
                confident[i] = conf >= super::retarget::MIN_DRIVING_CONFIDENCE && !freeze;
            }
            None => targets[i] = f64::NAN,
        }
    }
    (targets, confident, frozen)
}
