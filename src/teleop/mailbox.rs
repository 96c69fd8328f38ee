//! The newest unprocessed input: a one-slot mailbox. A newer input replaces an older one
//! that was not taken yet (counted as dropped), so a stale frame is never queued.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, PoisonError};

use tokio::sync::Notify;
use tokio::time::Instant;

/// One slot, its wake-up and its drop count.
#[derive(Debug)]
pub struct Mailbox<T> {
    slot: Mutex<Option<(T, Instant)>>,
    notify: Notify,
    dropped: AtomicU64,
}

impl<T> Default for Mailbox<T> {
    fn default() -> Self {
        Self {
            slot: Mutex::new(None),
            notify: Notify::new(),
            dropped: AtomicU64::new(0),
        }
    }
}

impl<T> Mailbox<T> {
    /// Puts `input` in the slot; returns whether it replaced (dropped) an unprocessed one.
    pub fn put(&self, input: T) -> bool {
        let old = self
            .slot
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .replace((input, Instant::now()));
        let replaced = old.is_some();
        if replaced {
            self.count_drop();
        }
        self.notify.notify_one();
        replaced
    }

    /// The input and when it arrived, if any.
    pub fn take(&self) -> Option<(T, Instant)> {
        self.slot
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take()
    }

    /// Resolves once an input may be waiting (a put since the last wake-up).
    pub async fn ready(&self) {
        self.notify.notified().await
    }

    /// Counts an input dropped downstream (replaced before it was used).
    pub fn count_drop(&self) {
        self.dropped.fetch_add(1, Ordering::Relaxed);
    }

    /// Inputs dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn the_newest_input_wins_and_the_rest_are_counted() {
        let m = Mailbox::default();
        assert!(!m.put(1));
        assert!(m.put(2));
        assert!(m.put(3));
        m.ready().await; // one stored wake-up
        assert_eq!(m.take().map(|t| t.0), Some(3));
        assert!(m.take().is_none());
        assert_eq!(m.dropped(), 2);
    }
}
