//! A robot's stop latch: set by an e-stop, `StopAll` or a tracking error, cleared only by
//! a Resume from the session that holds the robot. It lives in the robot's registry entry,
//! so it outlives sessions; a session watches it, so a stop never waits behind inputs.

use std::time::SystemTime;

use tokio::sync::watch;

/// What set the latch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopKind {
    EStop,
    TrackingError,
}

/// A latched stop.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Stopped {
    pub kind: StopKind,
    pub reason: String,
    pub since: SystemTime,
    /// The key that set it (`None`: the service itself, as for a tracking error, or a
    /// server without keys). Resuming a stop set by another key needs `admin`.
    pub by: Option<String>,
}

/// The latch; cheap to share (`Arc`) and to watch.
#[derive(Debug)]
pub struct Latch {
    state: watch::Sender<Option<Stopped>>,
}

impl Default for Latch {
    fn default() -> Self {
        Self {
            state: watch::channel(None).0,
        }
    }
}

impl Latch {
    /// Latches a stop set by the service itself; false (and the first reason kept) when
    /// it already was.
    pub fn set(&self, kind: StopKind, reason: impl Into<String>) -> bool {
        self.set_by(kind, reason, None)
    }

    /// Latches a stop set by key `by`; false (and the first stop kept) when it already was.
    pub fn set_by(&self, kind: StopKind, reason: impl Into<String>, by: Option<&str>) -> bool {
        let reason = reason.into();
        self.state.send_if_modified(|s| match s {
            Some(_) => false,
            None => {
                *s = Some(Stopped {
                    kind,
                    reason,
                    since: SystemTime::now(),
                    by: by.map(str::to_string),
                });
                true
            }
        })
    }

    /// Releases the latch; returns what was latched.
    pub fn clear(&self) -> Option<Stopped> {
        let mut was = None;
        self.state.send_if_modified(|s| {
            was = s.take();
            was.is_some()
        });
        was
    }

    /// The latched stop, if any.
    pub fn get(&self) -> Option<Stopped> {
        self.state.borrow().clone()
    }

    /// A receiver that wakes on every change.
    pub fn watch(&self) -> watch::Receiver<Option<Stopped>> {
        self.state.subscribe()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn the_first_stop_wins_until_cleared_and_watchers_wake() {
        let l = Latch::default();
        let mut w = l.watch();
        assert!(l.set(StopKind::EStop, "a"));
        assert!(!l.set(StopKind::TrackingError, "b"), "already latched");
        w.changed().await.unwrap();
        assert_eq!(l.get().unwrap().reason, "a");
        assert_eq!(l.clear().unwrap().kind, StopKind::EStop);
        assert!(l.get().is_none());
        assert!(l.clear().is_none());
    }
}
