//! `posebridge bench-robot`: retarget + governor time per frame, and the safety scenarios
//! of docs/retargeting.md measured on the stream the robot receives (sent positions and
//! their execution times).

use nalgebra::{Rotation3, Vector3};

use super::human::{synthesize_hand, ArmAngles, Side, WristAngles};
use super::registry::{HumanAngle, Robot, RobotRegistry};
use super::retarget::{command, governor, hold_all, home, Command, Flag, Inputs, RetargetMode};
use crate::ik::fill::{Joint, JointSource, MEAN_BONES};

fn joint(name: &'static str, p: Vector3<f64>) -> Joint {
    Joint {
        name,
        x: p.x as f32,
        y: p.y as f32,
        z: p.z as f32,
        visibility: 0.95,
        source: JointSource::Detected,
        confidence: None,
        clamped: false,
        expected_error_m: None,
        side_swapped: false,
    }
}

/// A seeded generator: uniform in [0, 1), and standard normal by Box–Muller.
struct Rng(u64);

impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform().max(1e-12), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// A right-arm person at the given angles (torso upright, facing the camera).
fn person(arm: &ArmAngles, wrist: &WristAngles) -> Vec<Joint> {
    let (k, h) = synthesize_hand(Side::Right, arm, wrist, &Rotation3::identity());
    let thumb = h.index + (h.index - h.pinky).normalize() * 0.05;
    vec![
        joint("left_shoulder", k.left_shoulder),
        joint("right_shoulder", k.right_shoulder),
        joint("left_hip", k.left_hip),
        joint("right_hip", k.right_hip),
        joint("right_elbow", k.elbow),
        joint("right_wrist", k.wrist),
        joint("right_index", h.index),
        joint("right_pinky", h.pinky),
        joint("right_thumb", thumb),
    ]
}

/// Every body keypoint moved by Gaussian noise of `sigma` metres per axis; the hand's
/// keypoints move with the wrist.
fn noisy(joints: &[Joint], sigma: f64, rng: &mut Rng) -> Vec<Joint> {
    let mut wrist = [0.0f32; 3];
    joints
        .iter()
        .map(|j| {
            let d = if j.name.ends_with("_index")
                || j.name.ends_with("_pinky")
                || j.name.ends_with("_thumb")
            {
                wrist
            } else {
                [
                    (sigma * rng.normal()) as f32,
                    (sigma * rng.normal()) as f32,
                    (sigma * rng.normal()) as f32,
                ]
            };
            if j.name.ends_with("_wrist") {
                wrist = d;
            }
            Joint {
                x: j.x + d[0],
                y: j.y + d[1],
                z: j.z + d[2],
                ..j.clone()
            }
        })
        .collect()
}

/// One frame of a scenario: when it executes (s), and what the camera saw (`None`: the
/// stream holds with `flags`).
struct Frame {
    t: f64,
    joints: Option<Vec<Joint>>,
    flags: Vec<Flag>,
}

/// The commands a robot receives for `frames`, with their execution times.
fn run(robot: &Robot, mode: RetargetMode, frames: &[Frame]) -> Vec<(f64, Command)> {
    let mut governor = governor(robot, &home(robot), 1.0);
    let mut out = Vec::with_capacity(frames.len());
    let mut last_t = 0.0;
    let mut last_joints: Option<Vec<Joint>> = None;
    for f in frames {
        let dt = f.t - last_t;
        last_t = f.t;
        let cmd = match &f.joints {
            Some(joints) => {
                let inputs = Inputs {
                    joints,
                    previous_joints: last_joints.as_deref(),
                    dt: Some(dt),
                    reference: &MEAN_BONES,
                    max_expected_error_m: crate::robot::retarget::DEFAULT_MAX_EXPECTED_ERROR_M,
                };
                command(robot, mode, &mut governor, &inputs)
            }
            None => Some(hold_all(robot, &mut governor, Some(dt), &f.flags)),
        };
        let Some(cmd) = cmd else { break };
        last_joints.clone_from(&f.joints);
        out.push((f.t, cmd));
    }
    out
}

/// The worst ratio of the sent stream to each limit (position past its limit counts as
/// ratio > 1), by backward differences over the execution-time intervals:
/// v_k = Δp/Δt_k, a_k = Δv/Δt_k, j_k = Δa/Δt_k. On e-stop commands the
/// acceleration is taken against the stop deceleration.
#[derive(Clone, Copy, Debug, Default)]
pub struct Ratios {
    pub position: f64,
    pub velocity: f64,
    pub acceleration: f64,
    pub jerk: f64,
}

/// Per joint: velocity, acceleration, jerk limits the ratios are taken against.
fn limits(robot: &Robot) -> Vec<(f64, f64, f64, f64, f64)> {
    robot
        .model
        .joints
        .iter()
        .zip(&robot.config.acceleration)
        .zip(&robot.jerk)
        .map(|((j, &a), &jerk)| (j.lower, j.upper, j.velocity, a, jerk))
        .collect()
}

fn ratios(robot: &Robot, start: &[f64], stream: &[(f64, Command)]) -> Ratios {
    let lim = limits(robot);
    let mut r = Ratios::default();
    let n = lim.len();
    let (mut p, mut v, mut a) = (start.to_vec(), vec![0.0; n], vec![0.0; n]);
    let mut t = 0.0;
    for (tk, c) in stream {
        let dt = tk - t;
        t = *tk;
        for i in 0..n {
            let (lo, hi, vl, al, jl) = lim[i];
            // A stop may brake at the robot's stop deceleration.
            let stopping = c.status.iter().any(|s| s == "estop");
            let al = if stopping {
                al.max(robot.stop_deceleration[i])
            } else {
                al
            };
            let q = c.positions[i];
            let half = (hi - lo) / 2.0;
            let mid = (hi + lo) / 2.0;
            r.position = r.position.max((q - mid).abs() / half);
            let vk = (q - p[i]) / dt;
            let ak = (vk - v[i]) / dt;
            let jk = (ak - a[i]) / dt;
            r.velocity = r.velocity.max(vk.abs() / vl);
            r.acceleration = r.acceleration.max(ak.abs() / al);
            r.jerk = r.jerk.max(jk.abs() / jl);
            (p[i], v[i], a[i]) = (q, vk, ak);
        }
    }
    r
}

/// The range (max − min) a joint's command covers over a stream.
fn range(stream: &[(f64, Command)], joint: usize) -> f64 {
    let (lo, hi) = stream
        .iter()
        .fold((f64::MAX, f64::MIN), |(lo, hi), (_, c)| {
            (lo.min(c.positions[joint]), hi.max(c.positions[joint]))
        });
    hi - lo
}

fn figure(what: &str, joint: &str, value: f64) -> (String, Option<f64>) {
    (format!("{joint} {what} {value:.2} rad"), Some(value))
}

fn index(robot: &Robot, name: &str) -> usize {
    robot
        .model
        .joints
        .iter()
        .position(|j| j.name == name)
        .unwrap_or(0)
}

const NEUTRAL: WristAngles = WristAngles {
    flexion: 0.0,
    deviation: 0.0,
    pronation: 0.0,
};

fn arm(flexion: f64, abduction: f64, internal_rotation: f64, elbow_flexion: f64) -> ArmAngles {
    ArmAngles {
        flexion,
        abduction,
        internal_rotation,
        elbow_flexion,
    }
}

/// One measured scenario: its name, the ratios, and a scenario-specific figure.
pub struct Scenario {
    pub name: String,
    pub ratios: Ratios,
    pub figure: String,
    /// The figure's number (a joint range, rad), when it has one.
    pub value: Option<f64>,
}

fn frames_at(times: impl Iterator<Item = f64>, pose: impl Fn(f64) -> Vec<Joint>) -> Vec<Frame> {
    times
        .map(|t| Frame {
            t,
            joints: Some(pose(t)),
            flags: Vec::new(),
        })
        .collect()
}

/// Every scenario of docs/retargeting.md on `robot` (joint mode unless named).
pub fn scenarios(robot: &Robot) -> Vec<Scenario> {
    let home = robot.config.home.clone();
    let mut out = Vec::new();
    let mut push = |name: &str, stream: &[(f64, Command)], figure: (String, Option<f64>)| {
        out.push(Scenario {
            name: name.to_string(),
            ratios: ratios(robot, &home, stream),
            figure: figure.0,
            value: figure.1,
        })
    };
    let sweep = |t: f64| person(&arm(0.9 + 0.6 * (t * 2.0).sin(), 0.3, 0.2, 1.0), &NEUTRAL);
    // 5 ms / 200 ms gaps alternating (the case).
    let mut times = Vec::new();
    let mut t = 0.0;
    for k in 0..200 {
        t += if k % 2 == 0 { 0.005 } else { 0.2 };
        times.push(t);
    }
    let s = run(
        robot,
        RetargetMode::Joint,
        &frames_at(times.into_iter(), sweep),
    );
    push("gaps 5 / 200 ms, sweeping arm", &s, (String::new(), None));
    // Random gaps 2–200 ms with a teleport of the target every 0.5 s.
    let mut rng = Rng(7);
    let mut times = Vec::new();
    let mut t = 0.0;
    while t < 20.0 {
        t += 0.002 + 0.198 * rng.uniform();
        times.push(t);
    }
    let poses: Vec<ArmAngles> = (0..41)
        .map(|_| {
            arm(
                -0.3 + 2.0 * rng.uniform(),
                -0.2 + 1.2 * rng.uniform(),
                -1.0 + 2.0 * rng.uniform(),
                0.2 + 2.0 * rng.uniform(),
            )
        })
        .collect();
    let teleport = |t: f64| person(&poses[((t / 0.5) as usize).min(40)], &NEUTRAL);
    let s = run(
        robot,
        RetargetMode::Joint,
        &frames_at(times.into_iter(), teleport),
    );
    push(
        "gaps 2–200 ms, teleports every 0.5 s",
        &s,
        (String::new(), None),
    );
    // A 30 Hz oscillation: the target alternates every frame.
    let osc = |t: f64| {
        let k = (t * 30.0).round() as i64;
        person(
            &arm(if k % 2 == 0 { 0.6 } else { 1.0 }, 0.3, 0.2, 1.0),
            &NEUTRAL,
        )
    };
    let s = run(
        robot,
        RetargetMode::Joint,
        &frames_at((1..=300).map(|k| k as f64 / 30.0), osc),
    );
    push("30 Hz oscillation", &s, (String::new(), None));
    // Internal rotation crossing ±π (elbow bent 90°, upper arm forward-up): 2 s to settle
    // at 2.9 rad, then 3 s turning to 3.4 rad (−2.88 after atan2's branch cut).
    let wrap = |t: f64| {
        let rho = 2.9 + 0.5 * ((t - 2.0) / 3.0).clamp(0.0, 1.0);
        person(&arm(1.2, 0.2, rho, 1.57), &NEUTRAL)
    };
    let s = run(
        robot,
        RetargetMode::Joint,
        &frames_at((1..=150).map(|k| k as f64 / 30.0), wrap),
    );
    let w1 = index(robot, "wrist_1_joint");
    push(
        "internal rotation crossing ±π",
        &s,
        figure(
            "range while turning",
            &robot.model.joints[w1].name,
            range(&s[60..], w1),
        ),
    );
    let lift = 1;
    // The joint that follows the forearm's roll (wrist pronation).
    let roll = robot
        .mapped
        .iter()
        .position(|m| {
            m.is_some_and(|k| robot.config.mapping[k].angle == HumanAngle::WristPronation)
        })
        .unwrap_or(0);
    let mut rng = Rng(3);
    for (name, from, to, joint) in [
        (
            "T-pose (abduction 89°), 1 cm noise",
            arm(0.3, 1.0, 0.0, 0.3),
            arm(0.0, 89f64.to_radians(), 0.0, 0.3),
            lift,
        ),
        (
            "ordinary pose, 1 cm noise",
            arm(0.8, 0.3, 0.2, 1.2),
            arm(0.8, 0.3, 0.2, 1.2),
            lift,
        ),
        (
            "straight elbow, 1 cm noise",
            arm(1.0, 0.3, 0.0, 0.8),
            arm(1.0, 0.3, 0.0, 0.02),
            roll,
        ),
    ] {
        // 2 s settling at `from`, 1 s moving to `to`, then 10 s there with noise.
        let frames: Vec<Frame> = (1..=390)
            .map(|k| {
                let f = ((k as f64 - 60.0) / 30.0).clamp(0.0, 1.0);
                let mix = |x: f64, y: f64| x + (y - x) * f;
                let pose = person(
                    &arm(
                        mix(from.flexion, to.flexion),
                        mix(from.abduction, to.abduction),
                        mix(from.internal_rotation, to.internal_rotation),
                        mix(from.elbow_flexion, to.elbow_flexion),
                    ),
                    &NEUTRAL,
                );
                Frame {
                    t: k as f64 / 30.0,
                    joints: Some(if k > 90 {
                        noisy(&pose, 0.01, &mut rng)
                    } else {
                        pose
                    }),
                    flags: Vec::new(),
                }
            })
            .collect();
        let s = run(robot, RetargetMode::Joint, &frames);
        push(
            name,
            &s,
            figure(
                "range over the noisy 10 s",
                &robot.model.joints[joint].name,
                range(&s[90..], joint),
            ),
        );
    }
    // E-stop while sweeping fast: the braking the robot sees.
    let mut frames = frames_at((1..=45).map(|k| k as f64 / 30.0), |t| {
        person(&arm(0.2 + 1.6 * (t / 1.5), 0.3, 0.2, 1.0), &NEUTRAL)
    });
    frames.extend((46..=120).map(|k| Frame {
        t: k as f64 / 30.0,
        joints: None,
        flags: vec![Flag::EStop],
    }));
    let s = run(robot, RetargetMode::Joint, &frames);
    // From the first stop command to rest.
    let stopped = s[45..]
        .iter()
        .position(|(_, c)| c.velocities.iter().all(|v| *v == 0.0))
        .map(|k| (k + 1) as f64 / 30.0);
    push(
        "e-stop while moving",
        &s,
        match stopped {
            Some(t) => (format!("at rest {t:.2} s after the e-stop"), Some(t)),
            None => ("not at rest 2.5 s after the e-stop".to_string(), None),
        },
    );
    if robot.config.cartesian.is_some() {
        let lap = |t: f64| std::f64::consts::TAU * t / 4.0;
        // Towards the shoulder's vertical axis, then circling it 5 cm out, 4 s a lap.
        let axis = |t: f64| {
            let start = Vector3::new(0.0, 0.1, -0.3);
            let centre = Vector3::new(0.0, 0.1, 0.0);
            let f = ((t - 2.0) / 2.0).clamp(0.0, 1.0);
            let th = lap((t - 4.0).max(0.0));
            let r = 0.05 * f;
            reaching(start + (centre - start) * f + Vector3::new(r * th.cos(), 0.0, r * th.sin()))
        };
        let s = run(
            robot,
            RetargetMode::Cartesian,
            &frames_at((1..=600).map(|k| k as f64 / 30.0), axis),
        );
        let stopped = s[120..]
            .iter()
            .filter(|(_, c)| c.status.iter().any(|f| f.starts_with("singularity")))
            .count();
        let pan = range(&s[120..], 0);
        push(
            "cartesian: wrist circling 5 cm around the shoulder axis",
            &s,
            (
                format!(
                    "{} range while circling {pan:.2} rad; {stopped}/480 frames flagged singular",
                    robot.model.joints[0].name
                ),
                Some(pan),
            ),
        );
        // A closed path in the open: an 8 cm circle in front, five laps.
        let open = |t: f64| {
            let th = lap(t);
            reaching(Vector3::new(
                0.05 + 0.08 * th.cos(),
                0.3,
                -0.3 + 0.08 * th.sin(),
            ))
        };
        let s = run(
            robot,
            RetargetMode::Cartesian,
            &frames_at((1..=600).map(|k| k as f64 / 30.0), open),
        );
        // Repeatability: the command at the same circle point, lap 2 vs lap 5.
        let drift = (0..robot.model.dof())
            .map(|i| (s[239].1.positions[i] - s[599].1.positions[i]).abs())
            .fold(0.0, f64::max);
        push(
            "cartesian: 8 cm circle in front, five laps",
            &s,
            (format!("lap 2→5 drift {drift:.4} rad"), Some(drift)),
        );
    }
    out
}

/// A person whose right wrist is at `rel` from the shoulder (torso frame), the elbow
/// where bones of 0.3 and 0.25 m meet (bent forward), the hand held level and pointing
/// forward (the neutral hand: the tool keeps its home orientation).
fn reaching(rel: Vector3<f64>) -> Vec<Joint> {
    let mut j = person(&arm(0.8, 0.3, 0.2, 1.2), &NEUTRAL);
    let s = Vector3::new(j[1].x as f64, j[1].y as f64, j[1].z as f64);
    let w = s + rel;
    let d = rel.norm().max(1e-6);
    let u = rel / d;
    let along = (0.09 - 0.0625 + d * d) / (2.0 * d);
    let n = (Vector3::new(0.0, 0.0, -1.0) - u * (-u.z)).normalize();
    let e = s + u * along + n * (0.09 - along * along).max(0.0).sqrt();
    let hand = Vector3::new(0.0, 0.0, -0.09);
    j[4] = joint("right_elbow", e);
    j[5] = joint("right_wrist", w);
    j[6] = joint("right_index", w + hand + Vector3::new(0.0, -0.02, 0.0));
    j[7] = joint("right_pinky", w + hand + Vector3::new(0.0, 0.02, 0.0));
    j[8] = joint("right_thumb", w + hand + Vector3::new(0.0, -0.07, 0.0));
    j
}

/// Microseconds per frame of retarget + governor for `robot` in `mode`, over `frames`
/// frames of a wrist moving in a circle (`None` without that mode).
pub fn time_per_frame(robot: &Robot, mode: RetargetMode, frames: usize) -> Option<f64> {
    let mut governor = governor(robot, &home(robot), 1.0);
    let mut last: Vec<Joint> = Vec::new();
    let started = std::time::Instant::now();
    for i in 0..frames {
        let a = i as f64 * 0.05;
        let joints = person(
            &arm(0.9 + 0.3 * a.sin(), 0.3 + 0.2 * a.cos(), 0.2, 1.0),
            &WristAngles {
                flexion: 0.2 * a.sin(),
                deviation: 0.0,
                pronation: 0.3 * a.cos(),
            },
        );
        let inputs = Inputs {
            joints: &joints,
            previous_joints: (!last.is_empty()).then_some(last.as_slice()),
            dt: Some(0.033),
            reference: &MEAN_BONES,
            max_expected_error_m: crate::robot::retarget::DEFAULT_MAX_EXPECTED_ERROR_M,
        };
        command(robot, mode, &mut governor, &inputs)?;
        last = joints;
    }
    Some(started.elapsed().as_secs_f64() * 1e6 / frames.max(1) as f64)
}

/// The bench's report as markdown tables.
pub fn report(registry: &RobotRegistry, frames: usize) -> String {
    let mut s =
        String::from("| robot | mode | µs per frame (retarget + governor) |\n|---|---|---|\n");
    for robot in registry.robots.values() {
        for mode in [RetargetMode::Joint, RetargetMode::Cartesian] {
            if let Some(us) = time_per_frame(robot, mode, frames) {
                s += &format!("| {} | {mode:?} | {us:.1} |\n", robot.name);
            }
        }
    }
    s += "\n| robot | scenario | position | velocity | acceleration | jerk | figure |\n|---|---|---|---|---|---|---|\n";
    for robot in registry.robots.values() {
        for sc in scenarios(robot) {
            let r = sc.ratios;
            s += &format!(
                "| {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {} |\n",
                robot.name, sc.name, r.position, r.velocity, r.acceleration, r.jerk, sc.figure
            );
        }
    }
    s
}
