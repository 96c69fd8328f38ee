//! The bridge's one error enum, and the process exit code each maps to.

use thiserror::Error;

use crate::joints::JointError;

/// Why the bridge could not start, or stopped.
#[derive(Debug, Error)]
pub enum BridgeError {
    /// A ROS 2 entity (participant, node, topic, service) could not be created.
    #[error("ROS 2 setup failed creating {what}: {detail}")]
    Ros {
        /// The entity.
        what: String,
        /// RustDDS's reason.
        detail: String,
    },
    /// A topic or service name that ROS 2 does not accept.
    #[error("{field} {name:?} is not a valid ROS 2 name: {detail}")]
    Name {
        /// The option.
        field: &'static str,
        /// The name as given.
        name: String,
        /// Why.
        detail: String,
    },
    /// The TLS CA file could not be read.
    #[error("--ca {path}: {detail}")]
    Ca {
        /// The path as given.
        path: String,
        /// The I/O error.
        detail: String,
    },
    /// The token cannot be sent as an HTTP header value.
    #[error("--token is not a valid header value")]
    Token,
    /// A gRPC endpoint could not be reached.
    #[error("{url}: {detail}")]
    Connect {
        /// The endpoint.
        url: String,
        /// The transport's reason.
        detail: String,
    },
    /// ListRobots failed.
    #[error("ListRobots on {url}: {status}")]
    ListRobots {
        /// The endpoint.
        url: String,
        /// The server's status.
        status: Box<tonic::Status>,
    },
    /// The server has no such robot.
    #[error("the server has no robot {robot:?} (it has {known:?})")]
    UnknownRobot {
        /// The name asked for.
        robot: String,
        /// The server's robots.
        known: Vec<String>,
    },
    /// A joint mapping or joint state problem (refusal to start).
    #[error(transparent)]
    Joints(#[from] JointError),
    /// No joint state arrived in time.
    #[error("no joint state on {topic} within {seconds} s: no stream is started and nothing moves without one")]
    NoJointState {
        /// The topic.
        topic: String,
        /// The wait.
        seconds: f64,
    },
    /// The server refused the session (or the stream failed before it started).
    #[error("the server refused the session: {status}")]
    Refused {
        /// The server's status.
        status: Box<tonic::Status>,
    },
    /// The session's joint order is not the one ListRobots gave.
    #[error("the session's joints {session:?} differ from ListRobots' {listed:?}")]
    JointOrder {
        /// SessionStarted.joint_names.
        session: Vec<String>,
        /// ListRobots' joints.
        listed: Vec<String>,
    },
    /// The stream ended (server gone, network lost, session ended by the server); a
    /// final hold was published.
    #[error("teleop stream lost: {detail}")]
    StreamLost {
        /// What ended it.
        detail: String,
    },
}

impl BridgeError {
    /// The process exit code: 3 for a lost stream (a supervisor may restart the bridge,
    /// which waits for a fresh joint state again), 2 for a refusal to start.
    pub fn exit_code(&self) -> u8 {
        match self {
            BridgeError::StreamLost { .. } => 3,
            BridgeError::Ros { .. }
            | BridgeError::Name { .. }
            | BridgeError::Ca { .. }
            | BridgeError::Token
            | BridgeError::Connect { .. }
            | BridgeError::ListRobots { .. }
            | BridgeError::UnknownRobot { .. }
            | BridgeError::Joints(_)
            | BridgeError::NoJointState { .. }
            | BridgeError::Refused { .. }
            | BridgeError::JointOrder { .. } => 2,
        }
    }

    /// A ROS 2 creation error, naming the entity.
    pub fn ros(what: impl Into<String>, e: impl std::fmt::Debug) -> Self {
        BridgeError::Ros {
            what: what.into(),
            detail: format!("{e:?}"),
        }
    }
}
