//! The robot's measured state: checked against the robot (every refusal names its
//! field, nothing is clamped or defaulted), and compared with what was commanded for the
//! time it was measured.

use std::collections::VecDeque;

use crate::request::InvalidInput;
use crate::robot::registry::Robot;
use crate::robot::retarget::limits;
use crate::safety::governor::{check_state, JointState};

use super::types::MeasuredState;

/// `s` as a joint state of `robot`: one finite position within each joint's limits and one
/// finite velocity within its velocity limit per joint (the governor's own check). `field`
/// prefixes the field named in a refusal (`config.robot_state`, `state`).
pub fn validate(robot: &Robot, s: &MeasuredState, field: &str) -> Result<JointState, InvalidInput> {
    let state = JointState {
        positions: s.positions.clone(),
        velocities: s.velocities.clone(),
    };
    check_state(&limits(robot, 1.0), &state).map_err(|e| {
        InvalidInput::new(
            format!("{field}.{}", e.field()),
            format!(
                "{e} (robot {}: {})",
                robot.name,
                robot.model.joint_names().join(", ")
            ),
        )
    })?;
    Ok(state)
}

/// The commands of the last few seconds by execution time, to compare a measured state
/// with the command the robot was executing when it was measured.
#[derive(Clone, Debug, Default)]
pub struct Commanded {
    recent: VecDeque<(u64, Vec<f64>)>,
}

/// Commands kept: 5 s at 100 Hz.
const KEPT: usize = 500;

impl Commanded {
    /// Forgets everything before `at_us`, where the robot was anchored at `positions`.
    pub fn anchor(&mut self, at_us: u64, positions: &[f64]) {
        self.recent.clear();
        self.recent.push_back((at_us, positions.to_vec()));
    }

    pub fn push(&mut self, execute_at_us: u64, positions: &[f64]) {
        if self.recent.len() == KEPT {
            self.recent.pop_front();
        }
        self.recent.push_back((execute_at_us, positions.to_vec()));
    }

    /// The command in force at `time_us` (the last one due by then), if any.
    pub fn at(&self, time_us: u64) -> Option<&[f64]> {
        self.recent
            .iter()
            .rev()
            .find(|(t, _)| *t <= time_us)
            .map(|(_, p)| p.as_slice())
    }

    /// The joint whose measured position is farthest from the command in force at
    /// `time_us`, when that exceeds `limit`: (index, measured, commanded).
    ///
    /// ```
    /// use posebridge::teleop::state::Commanded;
    /// let mut c = Commanded::default();
    /// c.anchor(100, &[0.0, 0.0]);
    /// c.push(200, &[0.5, 0.0]);
    /// assert_eq!(c.diverged(150, &[0.3, 0.0], 0.35), None); // 0.3 from the anchor: fine
    /// assert_eq!(c.diverged(250, &[0.1, 0.0], 0.35), Some((0, 0.1, 0.5))); // 0.4 behind
    /// assert_eq!(c.diverged(50, &[9.0, 9.0], 0.35), None); // before the anchor: unknown
    /// ```
    pub fn diverged(
        &self,
        time_us: u64,
        measured: &[f64],
        limit: f64,
    ) -> Option<(usize, f64, f64)> {
        let commanded = self.at(time_us)?;
        commanded
            .iter()
            .zip(measured)
            .enumerate()
            .map(|(i, (c, m))| (i, *m, *c))
            .filter(|(_, m, c)| (m - c).abs() > limit)
            .max_by(|a, b| (a.1 - a.2).abs().total_cmp(&(b.1 - b.2).abs()))
    }
}
