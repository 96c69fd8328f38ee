//! Property tests of the safety governor: no input sequence, however wrong, makes a command
//! exceed a joint's position, velocity or acceleration limit, and a held joint at rest
//! does not move.

use posebridge::safety::governor::{Governor, GovernorOptions, JointLimits};
use proptest::prelude::*;

const LIMITS: [JointLimits; 3] = [
    JointLimits {
        lower: -1.0,
        upper: 1.0,
        velocity: 2.0,
        acceleration: 10.0,
    },
    JointLimits {
        lower: -3.0,
        upper: 3.0,
        velocity: 3.0,
        acceleration: 20.0,
    },
    JointLimits {
        lower: 0.0,
        upper: 0.04,
        velocity: 0.1,
        acceleration: 1.0,
    }, // a gripper
];

fn target() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -5.0..5.0f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => -1e12..1e12f64,
    ]
}

fn dt() -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => 0.001..0.05f64,
        1 => 0.05..10.0f64, // stalls
        1 => prop_oneof![Just(0.0), Just(-0.01), Just(f64::NAN), Just(f64::INFINITY)],
    ]
}

/// A step: targets, per-joint confidence (a person lost and found), dt.
fn step() -> impl Strategy<Value = (Vec<f64>, Vec<bool>, f64)> {
    (
        prop::collection::vec(target(), 3),
        prop::collection::vec(prop::bool::weighted(0.8), 3),
        dt(),
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn commands_never_exceed_any_limit(start in prop::collection::vec(-4.0..4.0f64, 3), steps in prop::collection::vec(step(), 1..120)) {
        let options = GovernorOptions::default();
        let mut g = Governor::new(LIMITS.to_vec(), options, &start);
        let mut prev = g.state().clone();
        for (targets, confident, dt) in steps {
            let out = g.step(&targets, &confident, dt);
            let valid_dt = dt.is_finite() && dt > 0.0;
            let step_dt = if valid_dt { dt.min(options.max_dt) } else { 0.0 };
            for (i, l) in LIMITS.iter().enumerate() {
                let (q, v) = (out.state.positions[i], out.state.velocities[i]);
                prop_assert!(q.is_finite() && v.is_finite());
                prop_assert!(q >= l.lower && q <= l.upper, "position {} outside [{}, {}]", q, l.lower, l.upper);
                prop_assert!(v.abs() <= l.velocity + 1e-9, "velocity {}", v);
                if valid_dt {
                    let dv = (v - prev.velocities[i]).abs();
                    prop_assert!(dv <= l.acceleration * step_dt * (1.0 + 1e-9) + 1e-9, "acceleration {} > {}", dv / step_dt, l.acceleration);
                    prop_assert!((q - prev.positions[i] - v * step_dt).abs() < 1e-9, "position and velocity agree");
                } else {
                    prop_assert_eq!(q, prev.positions[i], "an unusable dt moves nothing");
                }
                if out.held[i] && prev.velocities[i] == 0.0 {
                    prop_assert_eq!(q, prev.positions[i], "a held joint at rest does not move");
                }
            }
            prev = out.state.clone();
        }
    }
}
