//! Joint limits and joint states: the limits a governor keeps, the state it keeps them
//! on (commanded, or measured on the robot), and the check that a given state is within
//! them before a governor starts from it.

/// The limits of one joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimits {
    pub lower: f64,
    pub upper: f64,
    /// |velocity| bound (rad/s or m/s).
    pub velocity: f64,
    /// |acceleration| bound (rad/s² or m/s²).
    pub acceleration: f64,
    /// |jerk| bound (rad/s³ or m/s³).
    pub jerk: f64,
    /// |acceleration| bound while stopping for an e-stop.
    pub stop_deceleration: f64,
}

/// The state of every joint: commanded, or measured on the robot.
#[derive(Clone, Debug, PartialEq)]
pub struct JointState {
    pub positions: Vec<f64>,
    pub velocities: Vec<f64>,
}

impl JointState {
    /// `positions` at rest.
    pub fn at_rest(positions: Vec<f64>) -> Self {
        let n = positions.len();
        Self {
            positions,
            velocities: vec![0.0; n],
        }
    }
}

/// A joint state a governor cannot start from, naming the offending entry.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StateError {
    #[error("{field} has {got} values; the robot has {expected} joints")]
    Length {
        field: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("{field}[{index}] is not finite")]
    NonFinite { field: &'static str, index: usize },
    #[error("{field}[{index}] = {value} is outside [{lower}, {upper}]")]
    OutsideLimits {
        field: &'static str,
        index: usize,
        value: f64,
        lower: f64,
        upper: f64,
    },
}

impl StateError {
    /// The offending entry as a path below the state (`positions[2]`, `velocities`).
    pub fn field(&self) -> String {
        match self {
            StateError::Length { field, .. } => field.to_string(),
            StateError::NonFinite { field, index } => format!("{field}[{index}]"),
            StateError::OutsideLimits { field, index, .. } => format!("{field}[{index}]"),
        }
    }
}

/// Checks that `state` can be started from: one position and velocity per joint, finite,
/// positions within the limits, |velocity| within the velocity limit. Nothing is repaired.
///
/// ```
/// use posebridge::safety::governor::*;
/// let l = vec![JointLimits { lower: -1.0, upper: 1.0, velocity: 2.0, acceleration: 4.0, jerk: 40.0, stop_deceleration: 8.0 }];
/// assert!(check_state(&l, &JointState::at_rest(vec![1.0])).is_ok()); // on the limit
/// let e = check_state(&l, &JointState::at_rest(vec![1.01])).unwrap_err();
/// assert_eq!(e.field(), "positions[0]");
/// let e = check_state(&l, &JointState { positions: vec![0.0], velocities: vec![] }).unwrap_err();
/// assert_eq!(e.field(), "velocities");
/// let e = check_state(&l, &JointState { positions: vec![0.0], velocities: vec![-2.5] }).unwrap_err();
/// assert_eq!(e.field(), "velocities[0]");
/// ```
pub fn check_state(limits: &[JointLimits], state: &JointState) -> Result<(), StateError> {
    for (field, values) in [
        ("positions", &state.positions),
        ("velocities", &state.velocities),
    ] {
        if values.len() != limits.len() {
            return Err(StateError::Length {
                field,
                expected: limits.len(),
                got: values.len(),
            });
        }
        if let Some(index) = values.iter().position(|v| !v.is_finite()) {
            return Err(StateError::NonFinite { field, index });
        }
    }
    for (index, (l, &value)) in limits.iter().zip(&state.positions).enumerate() {
        if !(l.lower..=l.upper).contains(&value) {
            return Err(StateError::OutsideLimits {
                field: "positions",
                index,
                value,
                lower: l.lower,
                upper: l.upper,
            });
        }
    }
    for (index, (l, &value)) in limits.iter().zip(&state.velocities).enumerate() {
        if value.abs() > l.velocity {
            return Err(StateError::OutsideLimits {
                field: "velocities",
                index,
                value,
                lower: -l.velocity,
                upper: l.velocity,
            });
        }
    }
    Ok(())
}
