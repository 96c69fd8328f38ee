//! The server's clock as seen from here, from heartbeat round trips: commands carry
//! their execution time on the server's clock, trajectories need it on this one.

/// Offset estimate (server minus local, microseconds), kept from the round trips least
/// disturbed by queueing.
#[derive(Debug, Clone, Default)]
pub struct Clock {
    offset: Option<i64>,
    best_rtt: Option<u64>,
}

/// A round trip within this much of the best one seen still updates the offset (so a
/// drifting clock is followed); a slower one is queueing noise and is ignored.
const RTT_SLACK_US: u64 = 500;

impl Clock {
    /// One heartbeat: sent at `sent_us` (local), stamped `server_us` by the server, back
    /// at `now_us` (local).
    pub fn observe(&mut self, sent_us: u64, server_us: u64, now_us: u64) {
        let Some(rtt) = now_us.checked_sub(sent_us) else {
            return;
        };
        let best = self.best_rtt.map_or(rtt, |b| b.min(rtt));
        self.best_rtt = Some(best);
        if rtt <= best.saturating_mul(2) + RTT_SLACK_US {
            let midpoint = sent_us + rtt / 2;
            self.offset = Some(server_us as i64 - midpoint as i64);
        }
    }

    /// Server minus local, once a heartbeat has come back.
    pub fn offset_us(&self) -> Option<i64> {
        self.offset
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_offset_is_the_server_stamp_against_the_round_trip_midpoint() {
        let mut c = Clock::default();
        assert_eq!(c.offset_us(), None);
        c.observe(1_000, 6_100, 1_200);
        assert_eq!(c.offset_us(), Some(5_000));
        // A slow round trip does not move it.
        c.observe(2_000, 9_000, 12_000);
        assert_eq!(c.offset_us(), Some(5_000));
        // A fast one does.
        c.observe(3_000, 8_050, 3_100);
        assert_eq!(c.offset_us(), Some(5_000));
        c.observe(4_000, 9_150, 4_100);
        assert_eq!(c.offset_us(), Some(5_100));
    }
}
