//! What a request asks of a robot, and its validation in one place (shared by
//! `/v1/keypoints`, `/v1/frames` and the gRPC unary calls).

use super::{check_coordinates, landmark_index, InvalidInput};
use crate::ik::fill::{Joint, JointSource};
use crate::pose::topology::LANDMARK_NAMES;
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
                expected_error_m: None,
                side_swapped: false,
            });
        }
        Ok(Some(joints))
    }

    /// Seconds since the previous command, when both timestamps are known.
    pub fn dt(&self) -> Option<f64> {
        match (self.timestamp, self.previous) {
            (Some(now), Some(p)) => Some(now - p.timestamp),
            _ => None,
        }
    }
}
