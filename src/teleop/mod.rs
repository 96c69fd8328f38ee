//! Teleop sessions, independent of any transport: the robots a server drives (keyed by
//! `robot_id`, with their stop latches), a session's run loop (newest-input mailbox,
//! steady command schedule, watchdog, e-stop precedence), perception, and the governed
//! controller behind the gRPC `Teleop` stream.
pub mod error;
pub mod filter;
pub mod latch;
pub mod mailbox;
pub mod operator;
pub mod perceive;
pub mod registry;
pub mod run;
pub mod schedule;
pub mod session;
pub mod sessions;
pub mod settings;
pub mod shard;
pub mod state;
pub mod types;
