//! What a request asks of a robot, and its validation in one place (shared by
//! `/v1/keypoints`, `/v1/frames` and the gRPC unary calls).

use super::{check_coordinates, landmark_index, InvalidInput};
use crate::ik::fill::{Joint, JointSource};
use crate::pose::topology::LANDMARK_NAMES;
use crate::robot::registry::Robot;
use crate::robot::retarget::{PreviousCommand, RetargetMode};

/// At most one entry per BlazePose landmark in `previous.keypoints`.
pub const MAX_PREVIOUS_KEYPOINTS: usize = LANDMARK_NAMES.len();

/// A robot command request, borrowed from whichever transport carried it.
#[derive(Clone, Copy, Debug)]
pub struct CommandSpec<'a> {
    pub robot: &'a str,
    pub mode: RetargetMode,
    /// When the keypoints were captured, seconds (the clock of `previous.timestamp`).
    pub timestamp: Option<f64>,
    pub previous: Option<&'a PreviousCommand>,
}

impl CommandSpec<'_> {
    /// Checks the timestamps, the previous state and the previous keypoints; returns the
    /// previous keypoints as joints (for the speed check), if any.
    ///
    /// ```
    /// use posebridge::request::CommandSpec;
    /// use posebridge::robot::retarget::{PreviousCommand, RetargetMode};
    /// let previous: PreviousCommand = serde_json::from_str(
    ///     r#"{"positions": [0.0], "timestamp": 1.0, "keypoints": [{"name": "left_wrist", "x": 0, "y": 0, "z": 11}]}"#).unwrap();
    /// let spec = CommandSpec { robot: "ur5e", mode: RetargetMode::Joint, timestamp: Some(1.1), previous: Some(&previous) };
    /// assert_eq!(spec.validate().unwrap_err().field, "previous.keypoints[0].z");
    /// ```
    pub fn validate(&self) -> Result<Option<Vec<Joint>>, InvalidInput> {
        if let Some(t) = self.timestamp.filter(|t| !t.is_finite()) {
            return Err(InvalidInput::new(
                "timestamp",
                format!("{t} is not a finite number of seconds"),
            ));
        }
        let Some(p) = self.previous else {
            return Ok(None);
        };
        if !p.timestamp.is_finite() {
            return Err(InvalidInput::new(
                "previous.timestamp",
                "must be a finite number of seconds",
            ));
        }
        if let Some(i) = p.positions.iter().position(|v| !v.is_finite()) {
            return Err(InvalidInput::new(
                format!("previous.positions[{i}]"),
                "must be finite",
            ));
        }
        if let Some(i) = p.velocities.iter().flatten().position(|v| !v.is_finite()) {
            return Err(InvalidInput::new(
                format!("previous.velocities[{i}]"),
                "must be finite",
            ));
        }
        let Some(keypoints) = &p.keypoints else {
            return Ok(None);
        };
        if keypoints.len() > MAX_PREVIOUS_KEYPOINTS {
            return Err(InvalidInput::new(
                "previous.keypoints",
                format!(
                    "{} entries; at most {MAX_PREVIOUS_KEYPOINTS}, one per BlazePose landmark",
                    keypoints.len()
                ),
            ));
        }
        let mut joints = Vec::with_capacity(keypoints.len());
        for (i, k) in keypoints.iter().enumerate() {
            let at = |f: &str| format!("previous.keypoints[{i}].{f}");
            let index = landmark_index(&at, &k.name)?;
            check_coordinates(&at, [k.x, k.y, k.z])?;
            joints.push(Joint {
                name: LANDMARK_NAMES[index],
                x: k.x,
                y: k.y,
                z: k.z,
                visibility: 1.0,
                source: JointSource::Detected,
                confidence: None,
                clamped: false,
            });
        }
        Ok(Some(joints))
    }

    /// Checks the previous state against `robot`: one position (and, when given, one
    /// velocity) per joint, positions within the joint limits and velocities within the
    /// velocity limits. The governor resumes from this state, so a wrong one is refused,
    /// never replaced by home or clamped.
    ///
    /// ```
    /// use posebridge::request::CommandSpec;
    /// use posebridge::robot::registry::RobotRegistry;
    /// use posebridge::robot::retarget::{PreviousCommand, RetargetMode};
    /// let robots = RobotRegistry::load(&posebridge::config::Config::default().robots_dir()).unwrap();
    /// let ur5e = robots.get("ur5e").unwrap();
    /// let check = |json: &str| {
    ///     let previous: PreviousCommand = serde_json::from_str(json).unwrap();
    ///     let spec = CommandSpec { robot: "ur5e", mode: RetargetMode::Joint, timestamp: None, previous: Some(&previous) };
    ///     spec.check_state(ur5e).map_err(|e| e.field)
    /// };
    /// let six = "[0, -1.5, 1.5, 0, 0, 0]";
    /// assert!(check(&format!(r#"{{"positions": {six}, "velocities": [0,0,0,0,0,0], "timestamp": 1}}"#)).is_ok());
    /// assert_eq!(check(r#"{"positions": [0, 0], "timestamp": 1}"#), Err("previous.positions".into()));
    /// assert_eq!(check(&format!(r#"{{"positions": {six}, "velocities": [0], "timestamp": 1}}"#)), Err("previous.velocities".into()));
    /// assert_eq!(check(&format!(r#"{{"positions": {six}, "velocities": [0,1e6,0,0,0,0], "timestamp": 1}}"#)), Err("previous.velocities[1]".into()));
    /// ```
    pub fn check_state(&self, robot: &Robot) -> Result<(), InvalidInput> {
        let Some(p) = self.previous else {
            return Ok(());
        };
        let joints = &robot.model.joints;
        let n = joints.len();
        let count = |field: &str, got: usize| {
            InvalidInput::new(
                field,
                format!("{got} values; robot {} has {n} joints", robot.name),
            )
        };
        if p.positions.len() != n {
            return Err(count("previous.positions", p.positions.len()));
        }
        for (i, (q, j)) in p.positions.iter().zip(joints).enumerate() {
            // The governor never sends a position outside the limits.
            if *q < j.lower - 1e-9 || *q > j.upper + 1e-9 {
                return Err(InvalidInput::new(
                    format!("previous.positions[{i}]"),
                    format!(
                        "{q} is outside joint {}'s limits [{}, {}]",
                        j.name, j.lower, j.upper
                    ),
                ));
            }
        }
        let Some(velocities) = &p.velocities else {
            return Ok(());
        };
        if velocities.len() != n {
            return Err(count("previous.velocities", velocities.len()));
        }
        for (i, (v, j)) in velocities.iter().zip(joints).enumerate() {
            if v.abs() > j.velocity + 1e-9 {
                return Err(InvalidInput::new(
                    format!("previous.velocities[{i}]"),
                    format!(
                        "{v} exceeds joint {}'s velocity limit {}",
                        j.name, j.velocity
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Seconds since the previous command, when both timestamps are known.
    pub fn dt(&self) -> Option<f64> {
        match (self.timestamp, self.previous) {
            (Some(now), Some(p)) => Some(now - p.timestamp),
            _ => None,
        }
    }
}
