//! What the robot receives when the arm it follows is not to be trusted (issue 17): an
//! occluded elbow filled with more expected error than `ik.max_expected_error_m`, and a
//! left/right swap of the arms. Under irregular input timing, over a real stream, every
//! such command is flagged, and the sent positions (recomputed from positions and
//! execution times, nothing the server reports trusted) only brake from where the robot
//! was: no joint goes further than its stopping distance, or turns back.

use crate::common;
use crate::teleop_support::*;

use std::time::Duration;

use pb::teleop_request::Msg;
use posebridge::api::grpc::pb;
use posebridge::safety::envelope::excursion;

/// What the operator's input shows in one phase of the run.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Phase {
    /// The right arm seen, sweeping: the robot follows.
    Moving,
    /// The right elbow occluded (and its detection moved away) while the wrist goes
    /// somewhere else: the fill's expected error is above the bound.
    Uncertain,
    /// Both arms, their labels exchanged by the detector; the right arm flexing forward
    /// 0.1 rad an input (the wrist 5 cm: a human speed at every gap).
    Swapped,
}

/// Input `i` of the run, the `k`-th of its phase.
fn input(phase: Phase, i: u64, k: usize) -> pb::TeleopRequest {
    let sweep = -0.3 + 0.12 * (i as f32 * 0.45).sin();
    let keypoints = match phase {
        Phase::Moving => right_arm(sweep),
        Phase::Uncertain => {
            let mut k = right_arm(0.05);
            for p in k.iter_mut().filter(|p| p.name == "right_elbow") {
                p.visibility = Some(0.1);
                p.x = -0.05;
                p.z = -0.1;
            }
            k
        }
        Phase::Swapped => {
            let mut arm = right_arm(sweep);
            let (c, s) = ((k as f32 * 0.1).cos(), (k as f32 * 0.1).sin());
            for p in arm
                .iter_mut()
                .filter(|p| p.name == "right_elbow" || p.name == "right_wrist")
            {
                // About the right shoulder's x axis (y down, forward −z).
                let (y, z) = (p.y + 0.5, p.z);
                (p.y, p.z) = (y * c + z * s - 0.5, z * c - y * s);
            }
            with_left_arm(arm, true)
        }
    };
    pb::TeleopRequest {
        msg: Some(Msg::Keypoints(pb::KeypointsInput {
            keypoints,
            capture_time_us: i,
        })),
    }
}

/// From the state at the start of `held` (the three commands before it), each joint's
/// furthest travel in its direction of motion over `held`, over its stopping distance;
/// and its furthest travel against that direction (radians).
fn braking(name: &str, before: &[pb::JointCommand], held: &[pb::JointCommand]) -> (f64, f64) {
    let r = robot(name);
    let [c0, c1, c2] = before else {
        panic!("three commands before the hold")
    };
    let dt = |a: &pb::JointCommand, b: &pb::JointCommand| {
        (b.execute_at_us as f64 - a.execute_at_us as f64) * 1e-6
    };
    let (mut worst_over, mut worst_back) = (0.0f64, 0.0f64);
    for i in 0..r.model.joints.len() {
        let v1 = (c1.positions[i] - c0.positions[i]) / dt(c0, c1);
        let v2 = (c2.positions[i] - c1.positions[i]) / dt(c1, c2);
        let a2 = (v2 - v1) / dt(c1, c2);
        let dir = if v2 >= 0.0 { 1.0 } else { -1.0 };
        let stop = excursion(v2.abs(), a2 * dir, r.config.acceleration[i], r.jerk[i]);
        for c in held {
            let travel = (c.positions[i] - c2.positions[i]) * dir;
            worst_over = worst_over.max(travel - stop);
            worst_back = worst_back.max(-travel);
        }
    }
    (worst_over, worst_back)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_uncertain_fill_and_a_swap_only_brake_what_the_robot_receives() {
    let mut config = common::test_config();
    // Every fill is uncertain at this bound (the served estimates are ≥ 2 cm).
    config.ik.max_expected_error_m = 0.01;
    let server = common::serve_all(config, true).await;
    let mut s = started_patient(&server, "so101").await;
    let plan: Vec<Phase> = [
        (Phase::Moving, 30),
        (Phase::Uncertain, 12),
        (Phase::Moving, 30),
        (Phase::Swapped, 8),
        (Phase::Moving, 10),
    ]
    .into_iter()
    .flat_map(|(p, n)| std::iter::repeat_n(p, n))
    .collect();
    let n = plan.len() as u64;
    let tx = s.tx.clone();
    let reader = tokio::spawn(async move {
        let mut commands = Vec::new();
        loop {
            let (c, _) = s.any_command().await;
            let last = c.capture_time_us == n;
            commands.push(c);
            if last {
                return commands;
            }
        }
    });
    // Irregular gaps of 2–80 ms (seeded xorshift).
    let mut x: u64 = 0x2545F4914F6CDD1D;
    let mut k = 0;
    for (i, phase) in plan.iter().enumerate() {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        k = if i > 0 && plan[i - 1] == *phase {
            k + 1
        } else {
            0
        };
        tx.send(input(*phase, i as u64 + 1, k)).await.unwrap();
        tokio::time::sleep(Duration::from_millis(2 + x % 79)).await;
    }
    let commands = tokio::time::timeout(Duration::from_secs(30), reader)
        .await
        .expect("the last input's command")
        .unwrap();

    // Each command belongs to the phase of the newest input it was made from.
    let mut phase_of = Vec::with_capacity(commands.len());
    let mut current = Phase::Moving;
    for c in &commands {
        if c.capture_time_us != 0 {
            current = plan[c.capture_time_us as usize - 1];
            let flagged = (has(c, "uncertain_fill"), has(c, "side_swapped"));
            let expected = (current == Phase::Uncertain, current == Phase::Swapped);
            assert_eq!(
                flagged, expected,
                "input {}: {:?}",
                c.capture_time_us, c.status
            );
        }
        phase_of.push(current);
    }
    let mut checked = 0;
    let mut moved = 0.0f64;
    for held in [Phase::Uncertain, Phase::Swapped] {
        let start = phase_of.iter().position(|p| *p == held).unwrap();
        let end = start + phase_of[start..].iter().take_while(|p| **p == held).count();
        assert!(start >= 3 && end - start >= 5, "{held:?}: {start}..{end}");
        let before = &commands[start - 3..start];
        // The robot was moving when the phase began, so holding is not trivially still.
        moved = moved.max(
            before[2]
                .positions
                .iter()
                .zip(&before[0].positions)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max),
        );
        let (over, back) = braking("so101", before, &commands[start..end]);
        assert!(
            over <= 2e-3 && back <= 2e-3,
            "{held:?}: beyond the stopping distance by {over:.4} rad, back by {back:.4} rad"
        );
        checked += 1;
    }
    assert_eq!(checked, 2);
    assert!(
        moved > 1e-3,
        "the robot was moving before the holds ({moved})"
    );
    let (p, v, a, j) = check_limits("so101", &commands);
    assert_eq!(p, 0.0, "within the position limits");
    assert!(
        v <= 1.0 + 1e-9 && a <= 1.0 + 1e-6 && j <= 1.0 + 1e-6,
        "worst ratios to the limits: velocity {v:.3}, acceleration {a:.3}, jerk {j:.3}"
    );
}
