//! The safety governor: the last stage before a joint command leaves the service.
//!
//! Whatever it is asked for (NaN, jumps, stalls, oscillations, a person lost and found),
//! the stream it returns keeps every joint within its position limits, its velocity,
//! acceleration and jerk limits, measured the way the robot receives it: positions p_k at
//! execution times t_k, with v_k = Δp/Δt_k, a_k = Δv/Δt_k and j_k = Δa/Δt_k. `dt` is the
//! interval between this command's execution time and the previous one's, never capped:
//! the governor integrates over the interval the robot will actually see.
//!
//! Each step picks the joint's acceleration inside the jerk box (a ± j·Δt, within ±a_max)
//! so that braking at the limits from the new state still stops inside the position limits
//! and below the velocity limit ([`crate::safety::envelope`]), whatever the next interval.
//! Within that, a target is approached time-optimally (the acceleration whose braking rest
//! point is the target); a held joint brakes to rest and then stays exactly there. After a
//! long gap the step is also kept to what `leap_horizon` of full speed would cover, so a
//! robot that holds rather than interpolates between commands does not leap.

use serde::Serialize;

use super::envelope::{excursion, peak_velocity, rest_position, root_of, sup_where};
pub use super::limits::{check_state, JointLimits, JointState, StateError};

/// Governor settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GovernorOptions {
    /// Kept clear of each position limit by targets (MoveIt Servo's `joint_limit_margin`,
    /// 0.1 rad); braking envelopes use the limits themselves.
    pub margin: f64,
    /// Seconds: one command moves a joint at most as far as this long at full speed, so a
    /// long gap between commands never becomes one leap.
    pub leap_horizon: f64,
}

impl Default for GovernorOptions {
    fn default() -> Self {
        Self {
            margin: 0.1,
            leap_horizon: 0.1,
        }
    }
}

/// Why the robot is being stopped: an e-stop brakes at each joint's `stop_deceleration`,
/// the watchdog within the ordinary acceleration limit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopKind {
    EStop,
    Watchdog,
}

/// Why a joint's command differs from what was asked.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Intervention {
    /// The target was outside the position limits (less the margin), or braking for a
    /// limit shaped the step.
    PositionLimit,
    VelocityLimit,
    AccelerationLimit,
    JerkLimit,
    /// The target was NaN or infinite.
    NonFinite,
    /// The target came from keypoints below the confidence threshold.
    LowConfidence,
}

impl Intervention {
    /// Every kind, for metrics labels.
    pub const ALL: [Intervention; 6] = [
        Intervention::PositionLimit,
        Intervention::VelocityLimit,
        Intervention::AccelerationLimit,
        Intervention::JerkLimit,
        Intervention::NonFinite,
        Intervention::LowConfidence,
    ];

    /// The label used in metrics and responses.
    pub fn as_str(self) -> &'static str {
        match self {
            Intervention::PositionLimit => "position_limit",
            Intervention::VelocityLimit => "velocity_limit",
            Intervention::AccelerationLimit => "acceleration_limit",
            Intervention::JerkLimit => "jerk_limit",
            Intervention::NonFinite => "non_finite",
            Intervention::LowConfidence => "low_confidence",
        }
    }
}

/// A governed command.
#[derive(Clone, Debug, PartialEq)]
pub struct Governed {
    pub state: JointState,
    /// Per joint, the interventions applied.
    pub interventions: Vec<Vec<Intervention>>,
    /// Per joint: held this step (its target was refused).
    pub held: Vec<bool>,
}

/// One robot's governor.
#[derive(Clone, Debug)]
pub struct Governor {
    limits: Vec<JointLimits>,
    options: GovernorOptions,
    state: JointState,
    /// Per joint, the last step's acceleration (Δv/Δt), for the jerk limit.
    accelerations: Vec<f64>,
    /// Per joint, a latch the retargeting sets (a singular human angle froze it), kept
    /// with the commanded state so that its hysteresis survives between steps.
    frozen: Vec<bool>,
}

/// `x` within `[lo, hi]` (`lo` wins if they cross; never panics, unlike `f64::clamp`).
fn within(x: f64, lo: f64, hi: f64) -> f64 {
    x.min(hi).max(lo)
}

/// What one joint is asked to do this step.
#[derive(Clone, Copy, Debug)]
enum Aim {
    Target(f64),
    Hold,
}

impl Governor {
    /// A governor for a robot at `start` (measured or last commanded) with zero
    /// acceleration. Callers check `start` with [`check_state`] first; anything else is
    /// made safe here (missing or non-finite → mid-range at rest, clamped into limits)
    /// rather than trusted.
    pub fn new(limits: Vec<JointLimits>, options: GovernorOptions, start: &JointState) -> Self {
        let n = limits.len();
        let mut g = Self {
            limits,
            options,
            state: JointState {
                positions: vec![0.0; n],
                velocities: vec![0.0; n],
            },
            accelerations: vec![0.0; n],
            frozen: vec![false; n],
        };
        g.anchor(start);
        g
    }

    /// Jumps the commanded state to `measured` (reconnect, resume, engage: start from
    /// where the robot is) and forgets the acceleration history of every joint it moved,
    /// so the next command is within one step of `measured`. Callers validate `measured`
    /// with [`check_state`].
    pub fn anchor(&mut self, measured: &JointState) {
        for (i, l) in self.limits.iter().enumerate() {
            let q = measured.positions.get(i).copied().unwrap_or(f64::NAN);
            let v = measured.velocities.get(i).copied().unwrap_or(0.0);
            let q = if q.is_finite() {
                within(q, l.lower, l.upper)
            } else {
                (l.lower + l.upper) / 2.0
            };
            let v = if v.is_finite() {
                within(v, -l.velocity, l.velocity)
            } else {
                0.0
            };
            // Anchoring where the command already is changes nothing the robot sees: the
            // acceleration history stays, so the jerk limit still holds across it.
            if q != self.state.positions[i] || v != self.state.velocities[i] {
                self.accelerations[i] = 0.0;
            }
            self.state.positions[i] = q;
            self.state.velocities[i] = v;
            self.frozen[i] = false;
        }
    }

    /// Per joint, whether the retargeting froze it (see [`Governor::set_frozen`]).
    pub fn frozen(&self) -> &[bool] {
        &self.frozen
    }

    /// Latches (or releases) joint `i` as frozen; out-of-range indices are ignored.
    pub fn set_frozen(&mut self, i: usize, frozen: bool) {
        if let Some(f) = self.frozen.get_mut(i) {
            *f = frozen;
        }
    }

    /// The last commanded state.
    pub fn state(&self) -> &JointState {
        &self.state
    }

    /// The last step's accelerations (Δv/Δt per joint).
    pub fn accelerations(&self) -> &[f64] {
        &self.accelerations
    }

    /// The limits it keeps.
    pub fn limits(&self) -> &[JointLimits] {
        &self.limits
    }

    /// Governs one step towards `targets`, executing `dt` seconds after the previous
    /// command; `confident[i]` false (or a non-finite target) holds joint i. A non-finite
    /// or non-positive `dt` moves nothing.
    pub fn step(&mut self, targets: &[f64], confident: &[bool], dt: f64) -> Governed {
        let n = self.limits.len();
        let mut interventions = vec![Vec::new(); n];
        let aims: Vec<Aim> = (0..n)
            .map(|i| {
                let target = targets.get(i).copied().unwrap_or(f64::NAN);
                if !target.is_finite() {
                    interventions[i].push(Intervention::NonFinite);
                    Aim::Hold
                } else if !confident.get(i).copied().unwrap_or(false) {
                    interventions[i].push(Intervention::LowConfidence);
                    Aim::Hold
                } else {
                    Aim::Target(target)
                }
            })
            .collect();
        self.advance(&aims, dt, false, interventions)
    }

    /// Governs one step of holding every joint (each decelerates to rest within its
    /// ordinary limits), `dt` seconds after the previous command. A hold is the service's
    /// decision (a lost or implausible frame, a keep-out zone), so no joint is labelled
    /// with an intervention: the command's flags say why.
    pub fn hold(&mut self, dt: f64) -> Governed {
        let n = self.limits.len();
        self.advance(&vec![Aim::Hold; n], dt, false, vec![Vec::new(); n])
    }

    /// Governs one step of stopping every joint, `dt` seconds after the previous command:
    /// at its `stop_deceleration` for an e-stop, its acceleration limit for the watchdog.
    pub fn stop(&mut self, kind: StopKind, dt: f64) -> Governed {
        let n = self.limits.len();
        // The watchdog fires on every input gap past the hold timeout: it brakes within
        // the ordinary limits, so a network hiccup is not a hard stop.
        let hard = kind == StopKind::EStop;
        self.advance(&vec![Aim::Hold; n], dt, hard, vec![Vec::new(); n])
    }

    fn advance(
        &mut self,
        aims: &[Aim],
        dt: f64,
        stopping: bool,
        mut interventions: Vec<Vec<Intervention>>,
    ) -> Governed {
        let dt_ok = dt.is_finite() && dt > 0.0;
        let mut held = vec![false; aims.len()];
        for (i, aim) in aims.iter().enumerate() {
            let l = self.limits[i];
            let aim = match *aim {
                Aim::Hold => {
                    held[i] = true;
                    Aim::Hold
                }
                Aim::Target(t) => {
                    let (lo, hi) = (l.lower + self.options.margin, l.upper - self.options.margin);
                    let (lo, hi) = if lo <= hi {
                        (lo, hi)
                    } else {
                        let mid = (l.lower + l.upper) / 2.0;
                        (mid, mid)
                    };
                    if t < lo || t > hi {
                        interventions[i].push(Intervention::PositionLimit);
                    }
                    Aim::Target(within(t, lo, hi))
                }
            };
            if !dt_ok {
                continue;
            }
            let (p, v, a) = (
                self.state.positions[i],
                self.state.velocities[i],
                self.accelerations[i],
            );
            let (x, why) = joint_step(&l, &self.options, (p, v, a), aim, dt, stopping);
            interventions[i].extend(why);
            let next_p = within(p + (v + x * dt) * dt, l.lower, l.upper);
            let next_v = (next_p - p) / dt;
            self.accelerations[i] = (next_v - v) / dt;
            self.state.velocities[i] = next_v;
            self.state.positions[i] = next_p;
        }
        Governed {
            state: self.state.clone(),
            interventions,
            held,
        }
    }
}

/// One joint's acceleration for this step, and what limited it.
fn joint_step(
    l: &JointLimits,
    options: &GovernorOptions,
    (p, v, a): (f64, f64, f64),
    aim: Aim,
    dt: f64,
    stopping: bool,
) -> (f64, Vec<Intervention>) {
    let accel = if stopping {
        l.stop_deceleration
    } else {
        l.acceleration
    };
    let jerk = l.jerk;
    // The jerk box, within ±accel; an acceleration beyond accel (after a harder stop)
    // returns towards it as fast as the jerk allows.
    let (jlo, jhi) = (a - jerk * dt, a + jerk * dt);
    let (lo, hi) = if jlo.max(-accel) <= jhi.min(accel) {
        (jlo.max(-accel), jhi.min(accel))
    } else if a > 0.0 {
        (jlo, jlo)
    } else {
        (jhi, jhi)
    };
    let next = |x: f64| {
        let v2 = v + x * dt;
        (p + v2 * dt, v2)
    };
    // Braking from the new state must keep the limits (monotone in x: a bisection finds
    // the boundary). Without any safe choice, brake as hard as the box allows.
    let up_ok = |x: f64| {
        let (p2, v2) = next(x);
        p2 + excursion(v2, x, accel, jerk) <= l.upper && peak_velocity(v2, x, jerk) <= l.velocity
    };
    let down_ok = |y: f64| {
        let (p2, v2) = next(-y);
        p2 - excursion(-v2, y, accel, jerk) >= l.lower && peak_velocity(-v2, y, jerk) <= l.velocity
    };
    let s_hi = sup_where(lo, hi, up_ok).unwrap_or(lo);
    let s_lo = sup_where(-hi, -lo, down_ok).map(|y| -y).unwrap_or(hi);
    let (s_lo, s_hi) = if s_lo <= s_hi {
        (s_lo, s_hi)
    } else {
        let m = 0.5 * (s_lo + s_hi);
        (m, m)
    };
    // Within the bisection's last bits of rest: stop exactly (inside the box and the
    // envelopes, so no limit is bent), so that a held joint at rest stays bit-for-bit
    // where it is.
    let near_rest = v.abs() <= 1e-9 && a.abs() <= 1e-6;
    let settled = match aim {
        Aim::Target(g) => near_rest && (g - p).abs() <= 1e-9,
        Aim::Hold => near_rest,
    };
    let mut x = match aim {
        _ if settled => within(-v / dt, s_lo, s_hi),
        Aim::Target(g) => root_of(s_lo, s_hi, g, |x| {
            let (p2, v2) = next(x);
            rest_position(p2, v2, x, accel, jerk)
        }),
        Aim::Hold => root_of(s_lo, s_hi, 0.0, |x| {
            let v2 = v + x * dt;
            v2 + x * x.abs() / (2.0 * jerk)
        }),
    };
    let mut why = Vec::new();
    // A long gap: no more than `leap_horizon` of full speed in one command.
    let cap = l.velocity * (options.leap_horizon / dt).min(1.0);
    let capped = within(x, (-cap - v) / dt, (cap - v) / dt);
    if capped != x {
        why.push(Intervention::VelocityLimit);
    }
    x = within(within(capped, s_lo, s_hi), lo, hi);
    let eps = 1e-9 * (jerk * dt).max(1e-12);
    let at_box = (x - hi).abs() <= eps || (x - lo).abs() <= eps;
    if at_box && !matches!(aim, Aim::Hold) {
        let on_accel = (x.abs() - accel).abs() <= eps;
        why.push(if on_accel {
            Intervention::AccelerationLimit
        } else {
            Intervention::JerkLimit
        });
    } else if ((x - s_hi).abs() <= eps && s_hi < hi) || ((x - s_lo).abs() <= eps && s_lo > lo) {
        let v2 = v + x * dt;
        if matches!(aim, Aim::Target(_)) {
            why.push(if v2.abs() >= 0.999 * l.velocity {
                Intervention::VelocityLimit
            } else {
                Intervention::PositionLimit
            });
        }
    }
    why.dedup();
    (x, why)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> Vec<JointLimits> {
        vec![
            JointLimits {
                lower: -1.0,
                upper: 1.0,
                velocity: 2.0,
                acceleration: 10.0,
                jerk: 100.0,
                stop_deceleration: 20.0,
            };
            2
        ]
    }

    fn rest(q: [f64; 2]) -> JointState {
        JointState::at_rest(q.to_vec())
    }

    #[test]
    fn a_hold_decelerates_like_a_lost_target_but_labels_no_joint() {
        let moving = |g: &mut Governor| {
            for _ in 0..20 {
                g.step(&[0.8, -0.8], &[true, true], 0.01);
            }
        };
        let mut held = Governor::new(limits(), GovernorOptions::default(), &rest([0.0, 0.0]));
        let mut lost = held.clone();
        moving(&mut held);
        moving(&mut lost);
        for _ in 0..50 {
            let h = held.hold(0.01);
            let l = lost.step(&[f64::NAN, f64::NAN], &[false, false], 0.01);
            assert_eq!(h.state, l.state);
            assert_eq!(h.held, [true, true]);
            assert!(h.interventions.iter().all(Vec::is_empty), "{h:?}");
            assert!(l
                .interventions
                .iter()
                .all(|v| v.contains(&Intervention::NonFinite)));
        }
        assert!(held.state().velocities.iter().all(|v| v.abs() < 1e-9));
    }

    #[test]
    fn a_far_target_is_approached_within_limits_and_reached_without_overshoot() {
        let mut g = Governor::new(limits(), GovernorOptions::default(), &rest([0.0, 0.0]));
        let mut last = g.step(&[0.5, -5.0], &[true, true], 0.01);
        assert!(last.interventions[1].contains(&Intervention::PositionLimit));
        let mut peak: f64 = 0.0;
        for _ in 0..300 {
            last = g.step(&[0.5, -5.0], &[true, true], 0.01);
            peak = peak.max(last.state.positions[0]);
        }
        assert!(peak <= 0.5 + 1e-9, "no overshoot: {peak}");
        assert!((last.state.positions[0] - 0.5).abs() < 1e-6, "{last:?}");
        assert!(
            (last.state.positions[1] + 0.9).abs() < 1e-6,
            "stops at the margin"
        );
        assert!(last.state.velocities.iter().all(|v| v.abs() < 1e-4));
    }

    #[test]
    fn nan_and_low_confidence_hold_and_a_stall_does_not_leap() {
        let mut g = Governor::new(limits(), GovernorOptions::default(), &rest([0.0, 0.0]));
        for _ in 0..20 {
            g.step(&[0.8, 0.8], &[true, true], 0.01);
        }
        assert!(g.state().velocities[0] > 0.5);
        for _ in 0..100 {
            let out = g.step(&[f64::NAN, 0.8], &[true, false], 0.01);
            assert!(out.held[0] && out.held[1]);
        }
        let rest = g.state().clone();
        assert!(
            rest.velocities.iter().all(|v| *v == 0.0),
            "at rest: {rest:?}"
        );
        // Held and at rest: does not move, whatever dt.
        let out = g.step(&[f64::INFINITY, 0.0], &[true, false], 5.0);
        assert_eq!(out.state.positions, rest.positions);
        // After a 5 s silence a valid target moves at most leap_horizon of full speed.
        let out = g.step(&[-0.8, -0.8], &[true, true], 5.0);
        for i in 0..2 {
            let moved = (out.state.positions[i] - rest.positions[i]).abs();
            assert!(moved <= 2.0 * 0.1 + 1e-9, "moved {moved}");
            assert!(
                (out.state.velocities[i] * 5.0 - (out.state.positions[i] - rest.positions[i]))
                    .abs()
                    < 1e-12,
                "the velocity is what the robot sees over the 5 s"
            );
        }
    }

    #[test]
    fn anchoring_starts_from_the_measured_state() {
        let mut g = Governor::new(limits(), GovernorOptions::default(), &rest([0.0, 0.0]));
        for _ in 0..30 {
            g.step(&[0.8, -0.8], &[true, true], 0.01);
        }
        let measured = JointState {
            positions: vec![-0.5, 0.3],
            velocities: vec![0.0, 0.1],
        };
        g.anchor(&measured);
        let out = g.step(&[0.8, -0.8], &[true, true], 0.01);
        for i in 0..2 {
            let d = out.state.positions[i] - measured.positions[i];
            // One step from the measured velocity with at most j·Δt² of acceleration.
            assert!((d - measured.velocities[i] * 0.01).abs() <= 100.0 * 1e-4 * 1e-2 + 1e-12);
        }
    }

    #[test]
    fn a_stop_brakes_at_the_stop_deceleration() {
        let run = |stop: bool| {
            let mut g = Governor::new(limits(), GovernorOptions::default(), &rest([-0.9, 0.0]));
            for _ in 0..40 {
                g.step(&[0.9, 0.0], &[true, true], 0.01);
            }
            let mut steps = 0;
            while g.state().velocities[0] != 0.0 && steps < 1000 {
                let out = if stop {
                    g.stop(StopKind::EStop, 0.01)
                } else {
                    g.step(&[f64::NAN, 0.0], &[true, true], 0.01)
                };
                assert!(g.accelerations()[0].abs() <= if stop { 20.0 } else { 10.0 } + 1e-9);
                assert!(out.held[0]);
                steps += 1;
            }
            steps
        };
        let (stop, hold) = (run(true), run(false));
        assert!(stop < hold, "e-stop {stop} steps, hold {hold}");
    }
}
