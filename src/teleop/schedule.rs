//! The command schedule: commands go out on a steady grid of control periods, at most one
//! per period and (between inputs) one every period, each stamped with the time the robot
//! should execute it: its period's boundary plus a fixed delay. The governor is stepped
//! with the interval between execution times, so what it limits is what the robot sees.

use std::time::Duration;

use tokio::time::Instant;

/// One command's place on the schedule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Slot {
    /// Periods since the session started (the anchor is slot 0).
    pub index: u64,
    /// Seconds since the previous command's execution time (whole periods).
    pub dt: f64,
    /// When the robot should execute it (server clock, µs since the Unix epoch).
    pub execute_at_us: u64,
}

/// A session's schedule.
#[derive(Clone, Debug)]
pub struct Schedule {
    start: Instant,
    start_unix_us: u64,
    period: Duration,
    delay: Duration,
    last: u64,
}

impl Schedule {
    /// A schedule whose slot 0 (the anchor: the robot's measured state) is `start`, which
    /// is `start_unix_us` on the server's clock.
    pub fn new(start: Instant, start_unix_us: u64, period: Duration, delay: Duration) -> Self {
        Self {
            start,
            start_unix_us,
            period,
            delay,
            last: 0,
        }
    }

    /// When the next command is due.
    pub fn due(&self) -> Instant {
        self.start + self.period * (self.last + 1) as u32
    }

    /// The slot of a command sent at `now`: the next one after the last slot taken, as
    /// long as it still executes at least half a period after `now`. So a late wake-up
    /// (up to the execution delay less half a period) keeps its slot, and a loop that fell
    /// further behind skips slots: the governor gets the longer interval.
    ///
    /// ```
    /// use std::time::Duration;
    /// use tokio::time::Instant;
    /// use posebridge::teleop::schedule::Schedule;
    /// let t0 = Instant::now();
    /// let ms = Duration::from_millis;
    /// let mut s = Schedule::new(t0, 1_000_000, ms(10), ms(20));
    /// let a = s.take(t0 + ms(11)); // a millisecond late: still slot 1
    /// assert_eq!((a.index, a.dt, a.execute_at_us), (1, 0.01, 1_030_000));
    /// let b = s.take(t0 + ms(12)); // early: the next slot, never a second command in one
    /// assert_eq!(b.index, 2);
    /// let late = s.take(t0 + ms(44)); // 14 ms late: slot 3 still executes 6 ms ahead
    /// assert_eq!(late.index, 3);
    /// let c = s.take(t0 + ms(60)); // 20 ms late: slot 4 would execute now; skipped
    /// assert_eq!(c.index, 5);
    /// assert!((c.dt - 0.02).abs() < 1e-12);
    /// assert!(c.execute_at_us >= 1_000_000 + 60_000 + 5_000);
    /// ```
    pub fn take(&mut self, now: Instant) -> Slot {
        let elapsed = now.saturating_duration_since(self.start).as_secs_f64();
        let period = self.period.as_secs_f64();
        let earliest = (elapsed + period / 2.0 - self.delay.as_secs_f64()) / period;
        let index = (earliest.ceil().max(0.0) as u64).max(self.last + 1);
        let dt = (index - self.last) as f64 * period;
        self.last = index;
        let at = self.period.as_micros() as u64 * index + self.delay.as_micros() as u64;
        Slot {
            index,
            dt,
            execute_at_us: self.start_unix_us + at,
        }
    }

    pub fn period(&self) -> Duration {
        self.period
    }
}
