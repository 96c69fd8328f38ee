//! The status topic's JSON (std_msgs/String): the session state and the governor's flags,
//! for dashboards and for a supervisor node to act on.

use serde::Serialize;

/// Where the bridge is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// No fresh joint state yet: no stream, no motion.
    WaitingForJointState,
    /// A state arrived; the session is being opened.
    Starting,
    /// Commands flow to the controller.
    Streaming,
    /// The stream ended; a final hold was published and no motion follows.
    StreamLost,
    /// The bridge was told to stop (SIGINT/SIGTERM); a final hold was published.
    Stopped,
}

/// One status message.
#[derive(Debug, Clone, Serialize)]
pub struct Status {
    /// The phase.
    pub phase: Phase,
    /// posebridge's robot and the physical robot's id.
    pub robot: String,
    /// The robot id the session holds.
    pub robot_id: String,
    /// The session, once started.
    pub session_id: String,
    /// The latest command's sequence number.
    pub seq: u64,
    /// The latest command's status: "ok" or the governor's flags ("held", "estop", …).
    pub flags: Vec<String>,
    /// The robot's e-stop is latched (the latest command says so).
    pub estopped: bool,
    /// The latest session event (`KIND_…`) and its detail.
    pub last_event: Option<(String, String)>,
    /// Trajectories published.
    pub published: u64,
    /// Commands not published because their execution time had already passed.
    pub late: u64,
    /// Commands not published because the server's clock was not known yet (the first
    /// heartbeat's answer).
    pub unsynced: u64,
    /// Joint states that could not be read (mismatch, bad values) and were not sent.
    pub rejected_states: u64,
    /// Server clock minus this machine's, microseconds (from heartbeats).
    pub clock_offset_us: Option<i64>,
    /// The round trip behind that offset (its error is at most half of it).
    pub clock_rtt_us: Option<u64>,
}

impl Status {
    /// A fresh status for `robot` / `robot_id`.
    pub fn new(robot: &str, robot_id: &str) -> Self {
        Status {
            phase: Phase::WaitingForJointState,
            robot: robot.to_string(),
            robot_id: robot_id.to_string(),
            session_id: String::new(),
            seq: 0,
            flags: Vec::new(),
            estopped: false,
            last_event: None,
            published: 0,
            late: 0,
            unsynced: 0,
            rejected_states: 0,
            clock_offset_us: None,
            clock_rtt_us: None,
        }
    }

    /// The JSON text.
    pub fn json(&self) -> String {
        // A struct of strings, numbers and vectors always serializes.
        serde_json::to_string(self).unwrap_or_default()
    }
}
