//! Plausibility: is this still a person's arm? Occlusion, a swapped joint, a depth glitch
//! or another person's hand produce keypoints no arm can make; the frame is then refused
//! and the robot holds (seed 000's concern: wild coordinates damage transmissions).

use nalgebra::Vector3;

use crate::ik::bones::ArmBones;
use crate::ik::fill::Joint;

/// A measured bone this far from the reference (as a ratio either way) is not a person's
/// arm.
pub const BONE_TOLERANCE: f64 = 1.3;

/// The fastest a shoulder, elbow or wrist is taken to move, m/s. Fast human reaching peaks
/// at 2–3 m/s at the wrist and striking motions reach about 7–8 m/s; a teleoperator does
/// neither faster than this.
pub const MAX_KEYPOINT_SPEED: f64 = 8.0;

/// Frame-to-frame detector jitter allowed on top of the speed bound, metres.
pub const JITTER_M: f64 = 0.05;

/// The driving arm's landmark names: shoulder, elbow, wrist.
pub type ArmNames = (&'static str, &'static str, &'static str);

fn find<'a>(joints: &'a [Joint], name: &str) -> Option<&'a Joint> {
    joints.iter().find(|j| j.name == name)
}

fn v(j: &Joint) -> Vector3<f64> {
    Vector3::new(j.x as f64, j.y as f64, j.z as f64)
}

/// Whether a measured length is within [`BONE_TOLERANCE`] of the reference.
///
/// ```
/// use posebridge::safety::plausibility::bone_within;
/// assert!(bone_within(0.30, 0.30));
/// assert!(bone_within(0.389, 0.30)); // just under ×1.3
/// assert!(!bone_within(0.40, 0.30));
/// assert!(bone_within(0.231, 0.30) && !bone_within(0.22, 0.30)); // and ÷1.3
/// assert!(!bone_within(f64::NAN, 0.30));
/// ```
pub fn bone_within(measured: f64, reference: f64) -> bool {
    let ratio = measured / reference;
    ratio.is_finite() && (1.0 / BONE_TOLERANCE..=BONE_TOLERANCE).contains(&ratio)
}

/// Whether the arm's measured bones are within [`BONE_TOLERANCE`] of `reference`.
/// Missing joints are not implausible (they hold by confidence instead).
pub fn bones_plausible(arm: ArmNames, joints: &[Joint], reference: &ArmBones) -> bool {
    let (s, e, w) = arm;
    let (Some(s), Some(e), Some(w)) = (find(joints, s), find(joints, e), find(joints, w)) else {
        return true;
    };
    bone_within((v(e) - v(s)).norm(), reference.upper_arm as f64)
        && bone_within((v(w) - v(e)).norm(), reference.forearm as f64)
}

/// Whether a move of `distance` metres in `dt` seconds is humanly possible.
///
/// ```
/// use posebridge::safety::plausibility::{move_within, MAX_KEYPOINT_SPEED, JITTER_M};
/// let dt = 1.0 / 30.0;
/// let bound = MAX_KEYPOINT_SPEED * dt + JITTER_M; // 0.317 m at 30 fps
/// assert!(move_within(bound - 1e-9, dt));
/// assert!(!move_within(bound + 1e-9, dt));
/// assert!(move_within(0.04, 0.0)); // no time passed: only jitter
/// assert!(!move_within(f64::NAN, dt));
/// ```
pub fn move_within(distance: f64, dt: f64) -> bool {
    distance <= MAX_KEYPOINT_SPEED * dt.max(0.0) + JITTER_M
}

/// Whether every driving joint present in both frames moved at a human speed over `dt`.
pub fn speed_plausible(arm: ArmNames, previous: &[Joint], joints: &[Joint], dt: f64) -> bool {
    let (s, e, w) = arm;
    [s, e, w]
        .into_iter()
        .all(|name| match (find(previous, name), find(joints, name)) {
            (Some(a), Some(b)) => move_within((v(b) - v(a)).norm(), dt),
            _ => true,
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ik::fill::JointSource;

    fn joint(name: &'static str, x: f32) -> Joint {
        Joint {
            name,
            x,
            y: 0.0,
            z: 0.0,
            visibility: 1.0,
            source: JointSource::Detected,
            confidence: None,
            clamped: false,
            expected_error_m: None,
            side_swapped: false,
        }
    }

    #[test]
    fn a_teleport_is_refused_and_a_quick_move_is_not() {
        let arm = ("s", "e", "w");
        let before = [joint("s", 0.0), joint("e", 0.3), joint("w", 0.55)];
        let quick = [joint("s", 0.0), joint("e", 0.35), joint("w", 0.75)];
        let teleport = [joint("s", 0.0), joint("e", 0.3), joint("w", 1.5)];
        assert!(speed_plausible(arm, &before, &quick, 1.0 / 30.0));
        assert!(!speed_plausible(arm, &before, &teleport, 1.0 / 30.0));
        // After a second's pause the same jump is possible.
        assert!(speed_plausible(arm, &before, &teleport, 1.0));
        // A joint missing from either frame is not judged.
        assert!(speed_plausible(arm, &before[..2], &teleport, 1.0 / 30.0));
    }
}
