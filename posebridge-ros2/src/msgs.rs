//! The ROS 2 message types the bridge speaks, as their CDR wire layout (field order is
//! the `.msg` file's: serde serializes fields in declaration order, which is what
//! rosidl's DDS types do). Type names are rosidl's (`MessageTypeName::new("pkg", "Type")`
//! becomes `pkg::msg::dds_::Type_` on the wire), so a stock ROS 2 node matches them.

use std::time::{SystemTime, UNIX_EPOCH};

use ros2_client::Message;
use serde::{Deserialize, Serialize};

/// `builtin_interfaces/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds since the Unix epoch.
    pub sec: i32,
    /// Nanoseconds within the second, `[0, 1e9)`.
    pub nanosec: u32,
}

impl Time {
    /// From microseconds since the Unix epoch.
    pub fn from_micros(us: u64) -> Self {
        let (sec, nanosec) = split_micros(us);
        Time { sec, nanosec }
    }

    /// Microseconds since the Unix epoch; `None` for the zero stamp ("unset") or one
    /// before the epoch.
    pub fn to_micros(self) -> Option<u64> {
        let sec = u64::try_from(self.sec).ok()?;
        let us = sec * 1_000_000 + u64::from(self.nanosec) / 1_000;
        (us > 0).then_some(us)
    }
}

/// `builtin_interfaces/Duration`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Duration {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds, `[0, 1e9)`.
    pub nanosec: u32,
}

impl Duration {
    /// From a non-negative number of microseconds.
    pub fn from_micros(us: u64) -> Self {
        let (sec, nanosec) = split_micros(us);
        Duration { sec, nanosec }
    }
}

/// Seconds (saturating at i32::MAX, the year 2038 of ROS 2's own `Time`) and
/// nanoseconds (below 1e9 by construction).
fn split_micros(us: u64) -> (i32, u32) {
    let sec = i32::try_from(us / 1_000_000).unwrap_or(i32::MAX);
    let nanosec = ((us % 1_000_000) * 1_000) as u32;
    (sec, nanosec)
}

/// `std_msgs/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// When the data was measured or is meant for.
    pub stamp: Time,
    /// The coordinate frame (unused by joint messages; empty).
    pub frame_id: String,
}

/// `sensor_msgs/JointState`: the robot's measured joints (joint_state_broadcaster).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    /// Stamp of the measurement.
    pub header: Header,
    /// Joint names, the order of the arrays below.
    pub name: Vec<String>,
    /// Radians (metres for prismatic joints).
    pub position: Vec<f64>,
    /// Per joint, or empty when the hardware reports none.
    pub velocity: Vec<f64>,
    /// Per joint, or empty.
    pub effort: Vec<f64>,
}
impl Message for JointState {}

/// `trajectory_msgs/JointTrajectoryPoint`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointTrajectoryPoint {
    /// Target positions, in `joint_names` order.
    pub positions: Vec<f64>,
    /// Target velocities (with positions: the controller's cubic spline).
    pub velocities: Vec<f64>,
    /// Unused (empty).
    pub accelerations: Vec<f64>,
    /// Unused (empty).
    pub effort: Vec<f64>,
    /// When to be there, after `header.stamp`.
    pub time_from_start: Duration,
}

/// `trajectory_msgs/JointTrajectory`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointTrajectory {
    /// `stamp`: the trajectory's start (the points' times count from it).
    pub header: Header,
    /// The controller's joint names.
    pub joint_names: Vec<String>,
    /// The bridge sends one point per command.
    pub points: Vec<JointTrajectoryPoint>,
}
impl Message for JointTrajectory {}

/// `sensor_msgs/CompressedImage`: a robot-side camera (image_transport's `compressed`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Capture stamp.
    pub header: Header,
    /// e.g. `jpeg`, `png`, `rgb8; jpeg compressed bgr8`.
    pub format: String,
    /// The encoded image.
    pub data: Vec<u8>,
}
impl Message for CompressedImage {}

/// `std_msgs/String`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StringMsg {
    /// The text (the bridge's status JSON).
    pub data: String,
}
impl Message for StringMsg {}

/// `std_srvs/Trigger` request: empty, which rosidl encodes as one placeholder byte.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TriggerRequest {
    /// rosidl's placeholder for an empty structure.
    pub structure_needs_at_least_one_member: u8,
}
impl Message for TriggerRequest {}

/// `std_srvs/Trigger` response.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TriggerResponse {
    /// Whether the action was carried out (for e-stop: the server confirmed the latch).
    pub success: bool,
    /// What happened, for the operator.
    pub message: String,
}
impl Message for TriggerResponse {}

/// Microseconds since the Unix epoch on this machine's wall clock (0 before the epoch,
/// which no real clock is).
pub fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_round_trips_through_microseconds() {
        let t = Time::from_micros(1_766_350_000_123_456);
        assert_eq!(t.sec, 1_766_350_000);
        assert_eq!(t.nanosec, 123_456_000);
        assert_eq!(t.to_micros(), Some(1_766_350_000_123_456));
        assert_eq!(Time::default().to_micros(), None);
    }

    #[test]
    fn durations_split_seconds() {
        let d = Duration::from_micros(2_500_000);
        assert_eq!((d.sec, d.nanosec), (2, 500_000_000));
    }
}
