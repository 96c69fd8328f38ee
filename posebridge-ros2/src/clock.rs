//! The server's clock as seen from here, from heartbeat round trips: commands carry
//! their execution time on the server's clock, trajectories need it on this one.

use std::collections::VecDeque;

/// Offset estimate (server minus local, microseconds) from the fastest of the recent
/// round trips: queueing delays one direction more than the other, and the fastest round
/// trip bounds that error best (by half its length).
#[derive(Debug, Clone, Default)]
pub struct Clock {
    /// (round trip, offset) of the last `WINDOW` heartbeats.
    samples: VecDeque<(u64, i64)>,
}

/// Heartbeats kept: at one a second, the best of the last half minute, so a drifting
/// clock is followed.
const WINDOW: usize = 32;

impl Clock {
    /// One heartbeat: sent at `sent_us` (local), stamped `server_us` by the server, back
    /// at `now_us` (local).
    pub fn observe(&mut self, sent_us: u64, server_us: u64, now_us: u64) {
        let Some(rtt) = now_us.checked_sub(sent_us) else {
            return;
        };
        let midpoint = sent_us + rtt / 2;
        if self.samples.len() == WINDOW {
            self.samples.pop_front();
        }
        self.samples
            .push_back((rtt, server_us as i64 - midpoint as i64));
    }

    /// Server minus local, once a heartbeat has come back.
    pub fn offset_us(&self) -> Option<i64> {
        self.samples
            .iter()
            .min_by_key(|(rtt, _)| *rtt)
            .map(|(_, offset)| *offset)
    }

    /// The round trip behind the estimate (its error is at most half of it).
    pub fn rtt_us(&self) -> Option<u64> {
        self.samples.iter().map(|(rtt, _)| *rtt).min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fastest_round_trip_sets_the_offset() {
        let mut c = Clock::default();
        assert_eq!(c.offset_us(), None);
        c.observe(1_000, 6_100, 1_200);
        assert_eq!(c.offset_us(), Some(5_000));
        // A slow round trip (its reply queued) does not move it.
        c.observe(2_000, 7_050, 12_000);
        assert_eq!(c.offset_us(), Some(5_000));
        // A faster one does.
        c.observe(3_000, 8_150, 3_100);
        assert_eq!(c.offset_us(), Some(5_100));
        assert_eq!(c.rtt_us(), Some(100));
    }

    #[test]
    fn old_samples_leave_the_window() {
        let mut c = Clock::default();
        c.observe(0, 5_000, 10);
        for i in 1..=WINDOW as u64 {
            c.observe(i * 1_000, i * 1_000 + 7_000 + 50, i * 1_000 + 100);
        }
        assert_eq!(c.offset_us(), Some(7_000));
    }
}
