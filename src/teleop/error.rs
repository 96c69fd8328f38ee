//! The teleop layer's errors: the engine's, plus who holds a robot and how many sessions
//! fit. The transports map every variant (no wildcard) to their codes.

use crate::engine::EngineError;

/// Why a session could not start.
#[derive(Debug, thiserror::Error)]
pub enum TeleopError {
    #[error(transparent)]
    Engine(#[from] EngineError),
    /// Another session controls the robot.
    #[error(
        "robot {robot_id} is held by client {holder:?} (session {session_id}) since {since}{hint}"
    )]
    Held {
        robot_id: String,
        holder: String,
        session_id: String,
        /// RFC 3339, UTC.
        since: String,
        /// How to take over, or why not.
        hint: &'static str,
    },
    /// Another operator station is attached to the robot.
    #[error(
        "robot {robot_id} has operator {operator_id} (client {holder:?}) attached since {since}{hint}"
    )]
    OperatorHeld {
        robot_id: String,
        holder: String,
        operator_id: String,
        /// RFC 3339, UTC.
        since: String,
        /// How to take over, or why not.
        hint: &'static str,
    },
    /// No controller holds the robot, and the request needs one (a REST operator's input:
    /// it would drive nothing).
    #[error("no controller holds robot {robot_id}; connect the robot's controller first")]
    NoController { robot_id: String },
    #[error("{limit} teleop sessions already open; retry later")]
    TooManySessions { limit: usize },
    #[error("{limit} robot ids already known to this server; reuse one")]
    TooManyRobots { limit: usize },
    /// The displaced session did not let go in time.
    #[error(
        "robot {robot_id}: the previous session did not release it within {waited_ms} ms; retry"
    )]
    Busy { robot_id: String, waited_ms: u64 },
    /// Another replica owns the robot (the cluster's shard map, `[cluster]`).
    #[error(transparent)]
    NotOwner(#[from] super::shard::NotOwner),
}

impl TeleopError {
    /// A stable, machine-readable name for the error.
    pub fn kind(&self) -> &'static str {
        match self {
            TeleopError::Engine(e) => e.kind(),
            TeleopError::Held { .. } => "robot_held",
            TeleopError::OperatorHeld { .. } => "already_attached",
            TeleopError::NoController { .. } => "no_controller",
            TeleopError::TooManySessions { .. } | TeleopError::TooManyRobots { .. } => "overloaded",
            TeleopError::Busy { .. } => "robot_busy",
            TeleopError::NotOwner(_) => "wrong_replica",
        }
    }
}

/// `t` as RFC 3339 in UTC, to the second.
///
/// ```
/// use std::time::{Duration, UNIX_EPOCH};
/// use posebridge::teleop::error::rfc3339;
/// assert_eq!(rfc3339(UNIX_EPOCH), "1970-01-01T00:00:00Z");
/// assert_eq!(rfc3339(UNIX_EPOCH + Duration::from_secs(951_782_400)), "2000-02-29T00:00:00Z");
/// assert_eq!(rfc3339(UNIX_EPOCH + Duration::from_secs(1_765_829_376)), "2025-12-15T20:09:36Z");
/// ```
pub fn rfc3339(t: std::time::SystemTime) -> String {
    let secs = t
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default()
        .as_secs() as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}
