//! The audit log: one structured line per security-relevant event, on the tracing target
//! `posebridge::audit` (filter or route it with `RUST_LOG=posebridge::audit=info`). Lines
//! carry the key id, never a secret.

use std::net::SocketAddr;

/// What happened.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Event {
    SessionStart,
    SessionEnd,
    EStop,
    Resume,
    Takeover,
    /// A missing, malformed or unknown credential, or a missing scope.
    Refused,
}

impl Event {
    /// The `event` field of the line.
    pub fn as_str(self) -> &'static str {
        match self {
            Event::SessionStart => "session_start",
            Event::SessionEnd => "session_end",
            Event::EStop => "estop",
            Event::Resume => "resume",
            Event::Takeover => "takeover",
            Event::Refused => "refused",
        }
    }
}

/// Writes one audit line. `detail` is free text (the refusal reason, the e-stop reason),
/// truncated so a client cannot write megabytes into the log.
pub fn record(
    event: Event,
    key_id: Option<&str>,
    client: Option<SocketAddr>,
    robot: Option<&str>,
    detail: &str,
) {
    tracing::info!(
        target: "posebridge::audit",
        event = event.as_str(),
        key_id = key_id.unwrap_or("-"),
        client = %client.map(|c| c.to_string()).unwrap_or_else(|| "-".into()),
        robot = robot.unwrap_or("-"),
        detail = %super::truncated(detail),
        "audit"
    );
}
