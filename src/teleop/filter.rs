//! The One-Euro filter (Casiez, Roussel and Vogel, CHI 2012): a low-pass whose cutoff
//! rises with speed, so a still hand does not jitter and a fast one does not lag.
//! Defaults are MediaPipe's for world landmarks (`pose_landmark_filtering.pbtxt`:
//! min_cutoff 0.1 Hz, beta 40, derivate_cutoff 1 Hz, no value scaling: metres in).

/// Filter parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OneEuroParams {
    /// Cutoff at rest, Hz.
    pub min_cutoff: f64,
    /// Cutoff growth per unit of speed.
    pub beta: f64,
    /// Cutoff of the speed estimate, Hz.
    pub d_cutoff: f64,
}

impl Default for OneEuroParams {
    fn default() -> Self {
        Self {
            min_cutoff: 0.1,
            beta: 40.0,
            d_cutoff: 1.0,
        }
    }
}

/// The smoothing factor of a first-order low-pass at `cutoff` Hz for a step of `dt` s.
///
/// ```
/// use posebridge::teleop::filter::alpha;
/// assert_eq!(alpha(1.0, 0.0), 0.0); // no time: keep the old value
/// assert!((alpha(1.0, 1e9) - 1.0).abs() < 1e-6); // long gap: take the new value
/// let tau = 1.0 / (2.0 * std::f64::consts::PI);
/// assert!((alpha(1.0, tau) - 0.5).abs() < 1e-12); // dt = τ: halfway
/// ```
pub fn alpha(cutoff: f64, dt: f64) -> f64 {
    let tau = 1.0 / (2.0 * std::f64::consts::PI * cutoff);
    let dt = dt.max(0.0);
    dt / (dt + tau)
}

/// One scalar channel.
#[derive(Clone, Copy, Debug, Default)]
pub struct OneEuro {
    last: Option<(f64, f64)>,
}

impl OneEuro {
    /// Filters `x` observed `dt` seconds after the previous value; the first value and
    /// any non-finite input pass through (and a non-finite one resets the channel).
    pub fn filter(&mut self, x: f64, dt: f64, p: &OneEuroParams) -> f64 {
        let Some((prev, dprev)) = self.last.filter(|_| x.is_finite() && dt > 0.0) else {
            self.last = x.is_finite().then_some((x, 0.0));
            return x;
        };
        let dx = (x - prev) / dt;
        let dx = dprev + alpha(p.d_cutoff, dt) * (dx - dprev);
        let cutoff = p.min_cutoff + p.beta * dx.abs();
        let y = prev + alpha(cutoff, dt) * (x - prev);
        self.last = Some((y, dx));
        y
    }

    pub fn reset(&mut self) {
        self.last = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jitter_at_rest_is_smoothed_and_a_fast_move_is_followed() {
        let p = OneEuroParams::default();
        let dt = 1.0 / 30.0;
        let mut f = OneEuro::default();
        // ±5 mm jitter around 0.3 m: the output stays within a fraction of it.
        let mut worst: f64 = 0.0;
        for i in 0..120 {
            let x = 0.3 + if i % 2 == 0 { 0.005 } else { -0.005 };
            let y = f.filter(x, dt, &p);
            if i > 30 {
                worst = worst.max((y - 0.3).abs());
            }
        }
        assert!(worst < 0.0025, "jitter {worst}");
        // A 1 m/s move: within 2 cm of it after a third of a second.
        let mut y = 0.0;
        for i in 1..=10 {
            y = f.filter(0.3 + i as f64 * dt, dt, &p);
        }
        assert!(
            (0.3 + 10.0 * dt - y).abs() < 0.02,
            "lag {}",
            0.3 + 10.0 * dt - y
        );
    }
}
