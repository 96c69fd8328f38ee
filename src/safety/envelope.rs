//! Jerk-limited braking envelopes: how far a joint moving at velocity `v` with
//! acceleration `a` must still travel, at best, before it can be at rest, and how fast it
//! will go meanwhile. The governor keeps every command inside these envelopes, so that
//! braking within the acceleration and jerk limits always keeps the position and velocity
//! limits, whatever the next interval turns out to be.
//!
//! The governor's discrete state follows backward differences (v_k = Δp/Δt_k,
//! a_k = Δv/Δt_k): braking along these steps integrates a decreasing velocity at the end of
//! each interval, so it never travels further than the continuous envelope computed here.

/// The largest velocity reached while bringing `a` back to 0 at jerk `jerk` (the peak when
/// still accelerating; `v` otherwise).
///
/// ```
/// use posebridge::safety::envelope::peak_velocity;
/// assert_eq!(peak_velocity(1.0, 0.0, 10.0), 1.0);
/// assert_eq!(peak_velocity(1.0, -2.0, 10.0), 1.0); // already braking
/// assert!((peak_velocity(1.0, 2.0, 10.0) - 1.2).abs() < 1e-12); // 1 + 2²/(2·10)
/// ```
pub fn peak_velocity(v: f64, a: f64, jerk: f64) -> f64 {
    v + a.max(0.0).powi(2) / (2.0 * jerk)
}

/// The forward distance a joint at (`v`, `a`) still travels before it is at rest, braking
/// as hard as `accel` and `jerk` allow (0 when it is not going forward). A state braking
/// harder than a rest-to-rest stop needs (it will reverse) counts the distance to v = 0.
///
/// ```
/// use posebridge::safety::envelope::excursion;
/// assert_eq!(excursion(0.0, 0.0, 4.0, 40.0), 0.0);
/// assert_eq!(excursion(-1.0, 0.0, 4.0, 40.0), 0.0); // going the other way
/// // From 1 rad/s at a = 0, jerk 40 to −4 rad/s², hold, jerk back: T = 0.1 + 0.25 s,
/// // and the velocity profile is symmetric, so d = v·T/2.
/// assert!((excursion(1.0, 0.0, 4.0, 40.0) - 0.175).abs() < 1e-12);
/// // Without reaching the acceleration limit: d = v·√(v/J).
/// assert!((excursion(0.1, 0.0, 4.0, 40.0) - 0.1 * (0.1f64 / 40.0).sqrt()).abs() < 1e-12);
/// // Still accelerating: further than from a = 0.
/// assert!(excursion(1.0, 2.0, 4.0, 40.0) > 0.175);
/// ```
pub fn excursion(v: f64, a: f64, accel: f64, jerk: f64) -> f64 {
    if a <= 0.0 {
        if v <= 0.0 {
            return 0.0;
        }
        if v < a * a / (2.0 * jerk) {
            // Braking harder than needed: holding this deceleration stops it sooner.
            return v * v / (-2.0 * a);
        }
    }
    // The rest-to-rest stop through the instant the acceleration was (or will be) zero on
    // the current jerk line: velocity v1 there, then a symmetric profile lasting t.
    let v1 = v + a * a / (2.0 * jerk);
    if v1 <= 0.0 {
        return 0.0;
    }
    let s = a / jerk;
    let lead = v * s + a * s * s / 2.0 - jerk * s * s * s / 6.0;
    let t = if jerk * v1 <= accel * accel {
        2.0 * (v1 / jerk).sqrt()
    } else {
        accel / jerk + v1 / accel
    };
    (lead + v1 * t / 2.0).max(0.0)
}

/// Where a joint at `p` with (`v`, `a`) comes to rest braking at the limits (forward
/// excursion less backward excursion; increasing in each of p, v and a).
///
/// ```
/// use posebridge::safety::envelope::rest_position;
/// assert_eq!(rest_position(0.5, 0.0, 0.0, 4.0, 40.0), 0.5);
/// assert!((rest_position(0.5, -1.0, 0.0, 4.0, 40.0) - 0.325).abs() < 1e-12);
/// ```
pub fn rest_position(p: f64, v: f64, a: f64, accel: f64, jerk: f64) -> f64 {
    p + excursion(v, a, accel, jerk) - excursion(-v, -a, accel, jerk)
}

/// The largest `x` in `[lo, hi]` with `ok(x)`, for `ok` true below some point and false
/// above it; `None` when even `lo` fails.
pub fn sup_where(lo: f64, hi: f64, ok: impl Fn(f64) -> bool) -> Option<f64> {
    if ok(hi) {
        return Some(hi);
    }
    if !ok(lo) {
        return None;
    }
    let (mut a, mut b) = (lo, hi);
    for _ in 0..36 {
        let m = 0.5 * (a + b);
        if m <= a || m >= b {
            break;
        }
        if ok(m) {
            a = m;
        } else {
            b = m;
        }
    }
    Some(a)
}

/// The `x` in `[lo, hi]` where the increasing `f` crosses `goal` (an end when it does not).
pub fn root_of(lo: f64, hi: f64, goal: f64, f: impl Fn(f64) -> f64) -> f64 {
    sup_where(lo, hi, |x| f(x) <= goal).unwrap_or(lo)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Integrates braking in continuous time (fine steps) and compares.
    fn simulate(mut v: f64, mut a: f64, accel: f64, jerk: f64) -> f64 {
        let dt = 1e-5;
        let mut x = 0.0;
        let mut best = 0.0f64;
        for _ in 0..2_000_000 {
            // Time-optimal: brake harder while the rest-to-rest stop needs it.
            let want_more = v - a * a / (2.0 * jerk) > 0.0 || a > 0.0;
            let j = if want_more { -jerk } else { jerk };
            a = (a + j * dt).clamp(-accel, accel);
            v += a * dt;
            x += v * dt;
            best = best.max(x);
            if v <= 0.0 && a <= 0.0 {
                break;
            }
        }
        best
    }

    #[test]
    fn the_closed_form_matches_a_fine_simulation() {
        for &(v, a) in &[
            (1.0, 0.0),
            (0.2, 3.0),
            (2.0, -1.0),
            (0.05, 0.0),
            (-0.1, 3.5),
        ] {
            let got = excursion(v, a, 4.0, 40.0);
            let sim = simulate(v, a, 4.0, 40.0);
            assert!((got - sim).abs() < 1e-4, "v {v} a {a}: {got} vs {sim}");
        }
    }

    #[test]
    fn bisection_finds_the_boundary() {
        let x = sup_where(-1.0, 1.0, |x| x <= 0.25).unwrap();
        assert!((x - 0.25).abs() < 1e-12);
        assert_eq!(sup_where(0.0, 1.0, |_| false), None);
        assert_eq!(root_of(-1.0, 1.0, 5.0, |x| x), 1.0);
    }
}
