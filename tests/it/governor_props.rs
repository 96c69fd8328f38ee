//! Property tests of the safety governor on the stream a robot receives: positions p_k at
//! execution times t_k. Whatever the targets (teleports, 30 Hz oscillations, 2π jumps,
//! NaN), the timing (2–200 ms gaps, stalls, unusable intervals), stops and re-anchoring,
//! the backward differences v_k = Δp/Δt_k, a_k = Δv/Δt_k, j_k = Δa/Δt_k never exceed the
//! limits and nothing is NaN. The checker recomputes everything from the sent positions
//! and times; it trusts nothing the governor reports.

// The UR5e-like limits are the robot file's rounded figures, not π and 2π.
#![allow(clippy::approx_constant)]

use posebridge::safety::envelope::excursion;
use posebridge::safety::governor::{Governor, GovernorOptions, JointLimits, JointState, StopKind};
use proptest::prelude::*;

const LIMITS: [JointLimits; 3] = [
    JointLimits {
        lower: -1.0,
        upper: 1.0,
        velocity: 2.0,
        acceleration: 10.0,
        jerk: 100.0,
        stop_deceleration: 20.0,
    },
    // A UR5e-like wrist with a ±2π range.
    JointLimits {
        lower: -6.25,
        upper: 6.25,
        velocity: 3.0,
        acceleration: 8.0,
        jerk: 80.0,
        stop_deceleration: 8.0,
    },
    // A gripper.
    JointLimits {
        lower: 0.0,
        upper: 0.04,
        velocity: 0.1,
        acceleration: 1.0,
        jerk: 10.0,
        stop_deceleration: 0.5,
    },
];

/// What happens at one command.
#[derive(Clone, Debug)]
enum Event {
    Targets(Vec<f64>, Vec<bool>),
    Stop,
    /// The measured state replaces the commanded one (reconnect, resume).
    Anchor(Vec<f64>, Vec<f64>),
}

fn target() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -7.0..7.0f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => -1e12..1e12f64,
    ]
}

fn dt() -> impl Strategy<Value = f64> {
    prop_oneof![
        12 => 0.002..0.2f64,
        1 => 0.2..5.0f64, // silences
        1 => prop_oneof![Just(0.0), Just(-0.01), Just(f64::NAN), Just(f64::INFINITY)],
    ]
}

fn within_limits() -> impl Strategy<Value = (Vec<f64>, Vec<f64>)> {
    (
        (-1.0..=1.0f64, -6.25..=6.25f64, 0.0..=0.04f64),
        (-2.0..=2.0f64, -3.0..=3.0f64, -0.1..=0.1f64),
    )
        .prop_map(|((a, b, c), (x, y, z))| (vec![a, b, c], vec![x, y, z]))
        // A state that can still brake to rest inside its limits: one already sliding
        // into a limit cannot keep every limit, and the position limit wins.
        .prop_filter("stoppable", |(p, v)| {
            LIMITS.iter().enumerate().all(|(i, l)| {
                p[i] + excursion(v[i], 0.0, l.acceleration, l.jerk) <= l.upper
                    && p[i] - excursion(-v[i], 0.0, l.acceleration, l.jerk) >= l.lower
            })
        })
}

fn event() -> impl Strategy<Value = Event> {
    prop_oneof![
        20 => (prop::collection::vec(target(), 3), prop::collection::vec(prop::bool::weighted(0.85), 3))
            .prop_map(|(t, c)| Event::Targets(t, c)),
        2 => Just(Event::Stop),
        1 => within_limits().prop_map(|(p, v)| Event::Anchor(p, v)),
    ]
}

/// A 30 Hz oscillation between two targets, with a wrap-sized jump on the wrist.
fn oscillation() -> impl Strategy<Value = Vec<(Event, f64)>> {
    (-1.0..1.0f64, -1.0..1.0f64, 10..150usize).prop_map(|(a, b, n)| {
        (0..n)
            .map(|k| {
                let (x, w) = if k % 2 == 0 { (a, 3.1) } else { (b, -3.1) };
                (
                    Event::Targets(vec![x, w, 0.02 + 0.02 * x], vec![true; 3]),
                    1.0 / 30.0,
                )
            })
            .collect()
    })
}

fn stream() -> impl Strategy<Value = Vec<(Event, f64)>> {
    prop_oneof![
        3 => prop::collection::vec((event(), dt()), 1..150),
        1 => oscillation(),
    ]
}

/// Rounding in differences of differences grows as 1/Δt³; this is its bound.
fn slack(p: f64, dt: f64) -> f64 {
    16.0 * f64::EPSILON * (1.0 + p.abs()) / (dt * dt * dt)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn the_sent_stream_never_exceeds_any_limit((p0, v0) in within_limits(), events in stream()) {
        let start = JointState { positions: p0.clone(), velocities: v0.clone() };
        let mut g = Governor::new(LIMITS.to_vec(), GovernorOptions::default(), &start);
        // The robot's view: last sent position, and the derived velocity and acceleration.
        let (mut p, mut v, mut a) = (p0, v0, vec![0.0; 3]);
        // Since the last anchor, whether a stop happened (it may brake harder).
        let mut stopped = false;
        for (event, dt) in events {
            let out = match &event {
                Event::Targets(t, c) => g.step(t, c, dt),
                Event::Stop => {
                    stopped = true;
                    g.stop(StopKind::EStop, dt)
                }
                Event::Anchor(mp, mv) => {
                    let measured = JointState { positions: mp.clone(), velocities: mv.clone() };
                    g.anchor(&measured);
                    (p, v, a, stopped) = (mp.clone(), mv.clone(), vec![0.0; 3], false);
                    continue;
                }
            };
            let valid = dt.is_finite() && dt > 0.0;
            for (i, l) in LIMITS.iter().enumerate() {
                let q = out.state.positions[i];
                prop_assert!(q.is_finite() && out.state.velocities[i].is_finite());
                prop_assert!(q >= l.lower && q <= l.upper, "joint {} at {} outside [{}, {}]", i, q, l.lower, l.upper);
                if !valid {
                    prop_assert_eq!(q, p[i], "an unusable dt moves nothing");
                    continue;
                }
                let vk = (q - p[i]) / dt;
                let ak = (vk - v[i]) / dt;
                let jk = (ak - a[i]) / dt;
                let tol = slack(q, dt);
                let amax = if stopped { l.acceleration.max(l.stop_deceleration) } else { l.acceleration };
                prop_assert!(vk.abs() <= l.velocity * (1.0 + 1e-9) + tol * dt * dt, "joint {}: velocity {} > {}", i, vk, l.velocity);
                prop_assert!(ak.abs() <= amax * (1.0 + 1e-9) + tol * dt, "joint {}: acceleration {} > {}", i, ak, amax);
                prop_assert!(jk.abs() <= l.jerk * (1.0 + 1e-9) + tol, "joint {}: jerk {} > {} (dt {})", i, jk, l.jerk, dt);
                if out.held[i] && v[i] == 0.0 && a[i] == 0.0 {
                    prop_assert_eq!(q, p[i], "a held joint at rest does not move");
                }
                prop_assert!((out.state.velocities[i] - vk).abs() <= 1e-9 * (1.0 + vk.abs()), "the reported velocity is the one the robot sees");
                (p[i], v[i], a[i]) = (q, vk, ak);
            }
        }
    }
}
