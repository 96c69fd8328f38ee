//! Requests as the core receives them, and their validation: the keypoints request
//! (`/v1/keypoints`, gRPC `FillKeypoints`, stream frames of keypoints) and the robot command
//! spec every transport borrows from it. `ik` and `robot` are used from here, never the
//! other way round.

mod command;
mod keypoints;

pub use command::CommandSpec;
pub use keypoints::{ArmBonesIn, BonesIn, KeypointIn, KeypointsRequest, Validated, REQUIRED};

/// Coordinates beyond this many metres from the hips are not a person.
pub const MAX_COORDINATE_M: f32 = 10.0;

/// Why a request was refused: the field and the rule.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct InvalidInput {
    pub field: String,
    pub message: String,
}

/// Each of x, y, z must be a finite number of metres within [`MAX_COORDINATE_M`] of the
/// hips; `at` names the field (`keypoints[3].` + `x`).
///
/// ```
/// use posebridge::request::check_coordinates;
/// let at = |f: &str| format!("k.{f}");
/// assert!(check_coordinates(&at, [0.0, -10.0, 10.0]).is_ok()); // the bounds are inclusive
/// assert_eq!(check_coordinates(&at, [0.0, 10.01, 0.0]).unwrap_err().field, "k.y");
/// assert_eq!(check_coordinates(&at, [f32::NAN, 0.0, 0.0]).unwrap_err().field, "k.x");
/// ```
pub fn check_coordinates(at: &dyn Fn(&str) -> String, xyz: [f32; 3]) -> Result<(), InvalidInput> {
    for (f, v) in ["x", "y", "z"].into_iter().zip(xyz) {
        if !v.is_finite() {
            return Err(InvalidInput::new(at(f), "must be a finite number"));
        }
        if v.abs() > MAX_COORDINATE_M {
            return Err(InvalidInput::new(at(f), format!("{v} m is too far from the hips (limit {MAX_COORDINATE_M} m); coordinates are metres")));
        }
    }
    Ok(())
}

/// The index of a BlazePose landmark by name; `at` names the field (`keypoints[3].` +
/// `name`).
///
/// ```
/// use posebridge::request::landmark_index;
/// let at = |f: &str| format!("k.{f}");
/// assert_eq!(landmark_index(&at, "left_elbow"), Ok(13));
/// assert_eq!(landmark_index(&at, "elbow").unwrap_err().field, "k.name");
/// ```
pub fn landmark_index(at: &dyn Fn(&str) -> String, name: &str) -> Result<usize, InvalidInput> {
    crate::pose::topology::index_of(name).ok_or_else(|| {
        InvalidInput::new(at("name"), format!("unknown BlazePose landmark {name:?}"))
    })
}

impl InvalidInput {
    /// The one constructor: the field at fault (a JSON path such as `keypoints[3].x`) and
    /// the rule it broke.
    ///
    /// ```
    /// use posebridge::request::InvalidInput;
    /// let e = InvalidInput::new("robot", "must not be empty");
    /// assert_eq!(e.to_string(), "robot: must not be empty");
    /// ```
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            message: message.into(),
        }
    }
}
