//! SHIM until helper B's governor lands (docs: /work/briefs/BC-interface.md): the
//! robot's `max_tracking_error`, `Governor::anchor`, and the `tracking_error` /
//! `engaging` flags, with the contract's names and meanings, built on what exists today.
//! Each item says what replaces it.

use crate::robot::registry::Robot;
use crate::robot::retarget::{scaled_governor_for, PreviousCommand};
use crate::safety::governor::{Governor, JointState};

/// SHIM for `RobotConfig::max_tracking_error` (rad): commanded-vs-measured divergence
/// that holds the robot.
pub fn max_tracking_error(_robot: &Robot) -> f64 {
    0.35
}

/// SHIM for `Governor::anchor(measured)`: a governor whose commanded state is the
/// measured one (the caller validated it), so the next command is within one control step
/// of it. Today's `Governor::resume` clamps the velocities to the scaled limits, which
/// only matters with `speed_scale` < 1 and a robot moving faster than that.
pub fn anchored(robot: &Robot, measured: &JointState, speed_scale: f64) -> Governor {
    let previous = PreviousCommand {
        positions: measured.positions.clone(),
        velocities: Some(measured.velocities.clone()),
        timestamp: 0.0,
        keypoints: None,
    };
    scaled_governor_for(robot, Some(&previous), speed_scale)
}

/// SHIM for `Flag::TrackingError.as_str()`.
pub const TRACKING_ERROR: &str = "tracking_error";
/// SHIM for `Flag::Engaging.as_str()`.
pub const ENGAGING: &str = "engaging";
