//! The safety governor: the last stage before a joint command leaves the service.
//!
//! Whatever it is asked for (NaN, jumps, stalls, a person lost and found), every command it
//! returns keeps each joint within its position limits (less a margin), its velocity limit
//! and its acceleration limit, relative to the previous command. A joint that is held
//! (non-finite or low-confidence target) decelerates to rest at its acceleration limit and
//! then stays exactly where it is; stopping at once would itself break that limit.

use serde::Serialize;

/// The limits of one joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointLimits {
    pub lower: f64,
    pub upper: f64,
    /// |velocity| bound (rad/s or m/s).
    pub velocity: f64,
    /// |acceleration| bound (rad/s² or m/s²).
    pub acceleration: f64,
}

/// Governor settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GovernorOptions {
    /// Kept clear of each position limit (MoveIt Servo's `joint_limit_margin`, 0.1 rad).
    pub margin: f64,
    /// A step longer than this is treated as this long: after a stall the command does
    /// not leap by what the stall would have allowed.
    pub max_dt: f64,
}

impl Default for GovernorOptions {
    fn default() -> Self {
        Self {
            margin: 0.1,
            max_dt: 0.1,
        }
    }
}

/// Why a joint's command differs from what was asked.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Intervention {
    /// The target was outside the position limits (less the margin).
    PositionLimit,
    VelocityLimit,
    AccelerationLimit,
    /// The target was NaN or infinite.
    NonFinite,
    /// The target came from keypoints below the confidence threshold.
    LowConfidence,
}

impl Intervention {
    /// Every kind, for metrics labels.
    pub const ALL: [Intervention; 5] = [
        Intervention::PositionLimit,
        Intervention::VelocityLimit,
        Intervention::AccelerationLimit,
        Intervention::NonFinite,
        Intervention::LowConfidence,
    ];

    /// The label used in metrics and responses.
    pub fn as_str(self) -> &'static str {
        match self {
            Intervention::PositionLimit => "position_limit",
            Intervention::VelocityLimit => "velocity_limit",
            Intervention::AccelerationLimit => "acceleration_limit",
            Intervention::NonFinite => "non_finite",
            Intervention::LowConfidence => "low_confidence",
        }
    }
}

/// The commanded state of every joint.
#[derive(Clone, Debug, PartialEq)]
pub struct JointState {
    pub positions: Vec<f64>,
    pub velocities: Vec<f64>,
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
}

/// The largest speed at which a joint can move for one more step of `dt` and still stop
/// within `distance`, braking at `accel` (discrete time: v·dt + v²/2a ≤ d). Once a speed
/// obeys this bound, braking at `accel` keeps obeying it, so limits are never hit hard.
///
/// ```
/// use posebridge::safety::governor::stopping_speed;
/// assert_eq!(stopping_speed(0.0, 2.0, 0.01), 0.0);
/// assert!((stopping_speed(1.0, 2.0, 0.0) - 2.0).abs() < 1e-12); // continuous: v² = 2ad
/// let v = stopping_speed(1.0, 2.0, 0.1);
/// assert!((v * 0.1 + v * v / 4.0 - 1.0).abs() < 1e-12); // exactly on the bound
/// assert_eq!(stopping_speed(-0.5, 2.0, 0.01), 0.0); // already past: no speed toward it
/// ```
pub fn stopping_speed(distance: f64, accel: f64, dt: f64) -> f64 {
    let step = accel * dt;
    ((step * step + 2.0 * accel * distance.max(0.0)).sqrt() - step).max(0.0)
}

impl Governor {
    /// A governor for a robot at `start` (at rest; clamped into the limits).
    pub fn new(limits: Vec<JointLimits>, options: GovernorOptions, start: &[f64]) -> Self {
        let positions = limits
            .iter()
            .zip(start.iter().chain(std::iter::repeat(&0.0)))
            .map(|(l, &q)| {
                if q.is_finite() {
                    q.clamp(l.lower, l.upper)
                } else {
                    (l.lower + l.upper) / 2.0
                }
            })
            .collect();
        let n = limits.len();
        Self {
            limits,
            options,
            state: JointState {
                positions,
                velocities: vec![0.0; n],
            },
        }
    }

    /// A governor resuming from a commanded state (e.g. a stateless request's previous
    /// command). Non-finite values become rest at the nearest valid position; velocities
    /// are clamped to their limits.
    pub fn resume(limits: Vec<JointLimits>, options: GovernorOptions, state: &JointState) -> Self {
        let mut g = Self::new(limits, options, &state.positions);
        for (v, (l, &given)) in g
            .state
            .velocities
            .iter_mut()
            .zip(g.limits.iter().zip(&state.velocities))
        {
            *v = if given.is_finite() {
                given.clamp(-l.velocity, l.velocity)
            } else {
                0.0
            };
        }
        g
    }

    /// The last commanded state.
    pub fn state(&self) -> &JointState {
        &self.state
    }

    /// Governs one step of `dt` seconds towards `targets`; `confident[i]` false holds joint i.
    /// A missing or non-finite `dt` moves nothing.
    pub fn step(&mut self, targets: &[f64], confident: &[bool], dt: f64) -> Governed {
        let n = self.limits.len();
        let mut interventions = vec![Vec::new(); n];
        let mut held = vec![false; n];
        let dt_ok = dt.is_finite() && dt > 0.0;
        let dt = if dt_ok {
            dt.min(self.options.max_dt)
        } else {
            0.0
        };
        for i in 0..n {
            let l = self.limits[i];
            let (q, v) = (self.state.positions[i], self.state.velocities[i]);
            let target = targets.get(i).copied().unwrap_or(f64::NAN);
            let ok = confident.get(i).copied().unwrap_or(false);
            let desired = if !target.is_finite() {
                interventions[i].push(Intervention::NonFinite);
                None
            } else if !ok {
                interventions[i].push(Intervention::LowConfidence);
                None
            } else {
                Some(target)
            };
            let Some(goal) = desired else {
                held[i] = true;
                if dt > 0.0 {
                    // Decelerate at the limit to rest, then stay exactly there.
                    let next_v = v.signum() * (v.abs() - l.acceleration * dt).max(0.0);
                    let next_q = (q + next_v * dt).clamp(l.lower, l.upper);
                    self.state.velocities[i] = (next_q - q) / dt;
                    self.state.positions[i] = next_q;
                }
                continue;
            };
            let (lo, hi) = (l.lower + self.options.margin, l.upper - self.options.margin);
            let (lo, hi) = if lo <= hi {
                (lo, hi)
            } else {
                ((l.lower + l.upper) / 2.0, (l.lower + l.upper) / 2.0)
            };
            let goal = if goal < lo || goal > hi {
                interventions[i].push(Intervention::PositionLimit);
                goal.clamp(lo, hi)
            } else {
                goal
            };
            if dt == 0.0 {
                continue;
            }
            // Velocity that reaches the goal without overshoot, then the limits.
            let to_goal = goal - q;
            let approach = stopping_speed(to_goal.abs(), l.acceleration, dt);
            let mut next_v = (to_goal / dt).clamp(-approach, approach);
            if next_v.abs() > l.velocity {
                interventions[i].push(Intervention::VelocityLimit);
                next_v = next_v.clamp(-l.velocity, l.velocity);
            }
            let dv = l.acceleration * dt;
            if (next_v - v).abs() > dv {
                interventions[i].push(Intervention::AccelerationLimit);
                next_v = next_v.clamp(v - dv, v + dv);
            }
            // Never run into a hard limit faster than we can stop before it.
            next_v = next_v.clamp(
                -stopping_speed(q - l.lower, l.acceleration, dt),
                stopping_speed(l.upper - q, l.acceleration, dt),
            );
            let next_v = next_v.clamp((v - dv).max(-l.velocity), (v + dv).min(l.velocity));
            let next_q = (q + next_v * dt).clamp(l.lower, l.upper);
            self.state.velocities[i] = (next_q - q) / dt;
            self.state.positions[i] = next_q;
        }
        Governed {
            state: self.state.clone(),
            interventions,
            held,
        }
    }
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
                acceleration: 10.0
            };
            2
        ]
    }

    #[test]
    fn a_far_target_is_approached_within_limits_and_reached() {
        let mut g = Governor::new(limits(), GovernorOptions::default(), &[0.0, 0.0]);
        let mut last = g.step(&[0.5, -5.0], &[true, true], 0.01);
        assert!(last.interventions[1].contains(&Intervention::PositionLimit));
        for _ in 0..300 {
            last = g.step(&[0.5, -5.0], &[true, true], 0.01);
        }
        assert!((last.state.positions[0] - 0.5).abs() < 1e-9);
        assert!(
            (last.state.positions[1] + 0.9).abs() < 1e-9,
            "stops at the margin"
        );
        assert!(last.state.velocities.iter().all(|v| v.abs() < 1e-9));
    }

    #[test]
    fn nan_and_low_confidence_hold_and_a_stall_does_not_leap() {
        let mut g = Governor::new(limits(), GovernorOptions::default(), &[0.0, 0.0]);
        for _ in 0..20 {
            g.step(&[0.8, 0.8], &[true, true], 0.01);
        }
        let moving = g.state().velocities[0];
        assert!(moving > 0.5);
        let mut prev = g.state().clone();
        for k in 0..100 {
            let out = g.step(&[f64::NAN, 0.8], &[true, false], 0.01);
            assert!(out.held[0] && out.held[1]);
            assert!(
                out.state.velocities[0].abs() <= prev.velocities[0].abs() + 1e-12,
                "decelerating, step {k}"
            );
            prev = out.state.clone();
        }
        let rest = g.state().clone();
        assert!(rest.velocities.iter().all(|v| v.abs() < 1e-12), "at rest");
        // Held and at rest: does not move, whatever dt.
        let out = g.step(&[f64::INFINITY, 0.0], &[true, false], 5.0);
        assert_eq!(out.state.positions, rest.positions);
        // After a 5 s stall a valid target moves at most one capped step.
        let out = g.step(&[-0.8, -0.8], &[true, true], 5.0);
        for i in 0..2 {
            assert!((out.state.velocities[i]).abs() <= 10.0 * 0.1 + 1e-9);
        }
    }
}
