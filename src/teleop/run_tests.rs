//! The run loop under `tokio::time::pause`, with a recording driver: the schedule is
//! steady whatever the input timing, a stop wins over a queued input, the watchdog holds
//! at the steady rate, and a client that does not read is let go.

use std::sync::{Arc, Mutex};

use super::*;
use crate::robot::retarget::Command;
use crate::teleop::types::StepLatency;

/// What the driver was asked: the slot, the percept's capture time, the hold.
type Call = (Slot, Option<u64>, Option<HoldKind>);

#[derive(Default)]
struct Fake {
    calls: Arc<Mutex<Vec<Call>>>,
    resume_ok: bool,
}

/// Perception takes `capture_us % 1000` milliseconds (so tests choose it).
impl Driver for Fake {
    type Perceiver = ();
    type Percept = u64;

    fn perceive(_: (), input: SessionInput, _: Instant) -> BoxFuture<Perceived<Self>> {
        Box::pin(async move {
            let c = input.capture_us();
            tokio::time::sleep(Duration::from_millis(c % 1000)).await;
            let r = if c >= 900_000 {
                Err(format!("bad input {c}"))
            } else {
                Ok(c)
            };
            ((), r)
        })
    }

    fn command(&mut self, slot: &Slot, percept: Option<u64>, hold: Option<HoldKind>) -> Step {
        self.calls.lock().unwrap().push((*slot, percept, hold));
        Step {
            seq: 0,
            execute_at_us: 0,
            capture_us: percept.unwrap_or(0),
            received: None,
            command: Command {
                robot: "fake".into(),
                joint_names: vec!["j".into()],
                positions: vec![slot.index as f64],
                velocities: vec![0.0],
                status: vec!["ok".into()],
                limited_by: vec![vec![]],
            },
            hand: None,
            tracked: false,
            latency: StepLatency::default(),
            events: Vec::new(),
            view: percept.map(|_| Arc::new(crate::teleop::types::View::default())),
        }
    }

    fn measured(&mut self, state: MeasuredState, _: u64) -> Result<Option<String>, String> {
        match state.positions.first() {
            Some(p) if p.is_nan() => Err("state.positions[0]: NaN".into()),
            Some(p) if *p > 1.0 => Ok(Some("diverged".into())),
            _ => Ok(None),
        }
    }

    fn resume(&mut self, _: u64) -> Result<(), String> {
        if self.resume_ok {
            Ok(())
        } else {
            Err("resume: no fresh state".into())
        }
    }
}

struct Rig {
    desk: Arc<crate::teleop::operator::Desk>,
    mailbox: Arc<Mailbox<SessionInput>>,
    control: mpsc::Sender<Control<String>>,
    latch: Arc<Latch>,
    out: mpsc::Receiver<Output<String>>,
    calls: Arc<Mutex<Vec<Call>>>,
    shutdown: CancellationToken,
    displaced: CancellationToken,
    task: tokio::task::JoinHandle<Ended>,
}

fn config() -> LoopConfig {
    LoopConfig {
        period: Duration::from_millis(10),
        execute_delay: Duration::from_millis(20),
        hold_timeout: Duration::from_millis(100),
        idle_timeout: Duration::from_secs(5),
        min_interval: None,
    }
}

fn rig(config: LoopConfig, out_capacity: usize, resume_ok: bool) -> Rig {
    let calls = Arc::new(Mutex::new(Vec::new()));
    let mailbox = Arc::new(Mailbox::default());
    let latch = Arc::new(Latch::default());
    let (control, control_rx) = mpsc::channel(16);
    let (out_tx, out) = mpsc::channel(out_capacity);
    let shutdown = CancellationToken::new();
    let displaced = CancellationToken::new();
    let desk = Arc::new(crate::teleop::operator::Desk::new(
        "robot",
        latch.clone(),
        true,
        None,
    ));
    let parts = Parts {
        driver: Fake {
            calls: calls.clone(),
            resume_ok,
        },
        perceiver: (),
        mailbox: mailbox.clone(),
        control: control_rx,
        latch: latch.clone(),
        out: out_tx,
        shutdown: shutdown.clone(),
        displaced: displaced.clone(),
        displaced_by: Box::new(|| "bob".to_string()),
        metrics: Arc::new(Metrics::new(&[])),
        operator: desk.connect("controller", "fake", vec!["j".into()]),
    };
    let task = tokio::spawn(async move { run(parts, config).await.0 });
    Rig {
        desk,
        mailbox,
        control,
        latch,
        out,
        calls,
        shutdown,
        displaced,
        task,
    }
}

fn input(capture_us: u64) -> SessionInput {
    SessionInput::Keypoints {
        keypoints: Vec::new(),
        capture_us,
    }
}

/// Everything sent so far.
fn drain(out: &mut mpsc::Receiver<Output<String>>) -> Vec<Output<String>> {
    let mut v = Vec::new();
    while let Ok(o) = out.try_recv() {
        v.push(o);
    }
    v
}

fn steps(outputs: &[Output<String>]) -> Vec<&Step> {
    outputs
        .iter()
        .filter_map(|o| match o {
            Output::Step { step, .. } => Some(&**step),
            _ => None,
        })
        .collect()
}

fn events(outputs: &[Output<String>]) -> Vec<&SessionEvent> {
    outputs
        .iter()
        .filter_map(|o| match o {
            Output::Event { event, .. } => Some(event),
            _ => None,
        })
        .collect()
}

/// A deterministic gap sequence in [2, 200] ms.
fn gaps(n: usize) -> Vec<u64> {
    let mut x: u64 = 0x2545F4914F6CDD1D;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            2 + x % 199
        })
        .collect()
}

#[tokio::test(start_paused = true)]
async fn irregular_input_gives_a_steady_schedule_one_command_per_period() {
    let mut r = rig(config(), 100_000, false);
    let mut sent = Vec::new();
    for (i, gap) in gaps(60).into_iter().enumerate() {
        tokio::time::sleep(Duration::from_millis(gap)).await;
        // Perception takes 1–7 ms.
        let c = (i as u64 + 1) * 1000 + 1 + (i as u64 % 7);
        r.mailbox.put(input(c));
        sent.push(c);
    }
    tokio::time::sleep(Duration::from_millis(50)).await;
    let out = drain(&mut r.out);
    let steps = steps(&out);
    assert!(steps.len() > 500, "{} steps", steps.len());
    for w in steps.windows(2) {
        assert_eq!(w[1].seq, w[0].seq + 1);
        assert_eq!(
            w[1].execute_at_us - w[0].execute_at_us,
            10_000,
            "one command per period, never two in one, never a gap"
        );
    }
    let calls = r.calls.lock().unwrap().clone();
    assert!(calls.iter().all(|(s, _, _)| (s.dt - 0.01).abs() < 1e-12));
    // Every input was commanded once, in order, or counted as dropped.
    let commanded: Vec<u64> = calls.iter().filter_map(|c| c.1).collect();
    assert!(commanded.windows(2).all(|w| w[0] < w[1]));
    let dropped = match out.last() {
        Some(Output::Step { dropped, .. }) => *dropped,
        _ => r.mailbox.dropped(),
    };
    assert_eq!(commanded.len() as u64 + dropped, sent.len() as u64);
    // Gaps over the hold timeout made the watchdog hold, at the steady rate.
    assert!(calls.iter().any(|c| c.2 == Some(HoldKind::Watchdog)));
    r.task.abort();
}

#[tokio::test(start_paused = true)]
async fn a_percept_is_commanded_when_ready_not_at_the_next_boundary() {
    let mut r = rig(config(), 1000, false);
    tokio::time::sleep(Duration::from_millis(12)).await;
    // Perception takes 3 ms: ready at 15 ms, between the 10 and 20 ms boundaries.
    r.mailbox.put(input(1003));
    tokio::time::sleep(Duration::from_micros(3_500)).await;
    let out = drain(&mut r.out);
    let s = steps(&out);
    assert_eq!(s.len(), 2, "slot 1 at 10 ms, then the percept's at 15 ms");
    assert_eq!(s[1].capture_us, 1003, "sent when ready, not at 20 ms");
    let calls = r.calls.lock().unwrap().clone();
    // Slot 2 (whose period began at 10 ms), executing where the grid puts it.
    assert_eq!(calls[1].0.index, 2);
    assert_eq!(s[1].execute_at_us - s[0].execute_at_us, 10_000);
    // The 20 ms boundary's slot is taken: nothing more until slot 3 at 30 ms.
    tokio::time::sleep(Duration::from_millis(10)).await;
    assert!(
        steps(&drain(&mut r.out)).is_empty(),
        "never two in one slot"
    );
    tokio::time::sleep(Duration::from_millis(5)).await;
    let calls = r.calls.lock().unwrap().clone();
    assert_eq!(calls.len(), 3);
    assert_eq!((calls[2].0.index, calls[2].1), (3, None));
    r.task.abort();
}

#[tokio::test(start_paused = true)]
async fn an_estop_wins_over_the_input_being_perceived() {
    let mut r = rig(config(), 1000, true);
    tokio::time::sleep(Duration::from_millis(15)).await;
    // Perception takes 40 ms; the stop comes 5 ms into it.
    r.mailbox.put(input(1040));
    tokio::time::sleep(Duration::from_millis(5)).await;
    r.latch.set(StopKind::EStop, "button");
    tokio::time::sleep(Duration::from_millis(100)).await;
    let out = drain(&mut r.out);
    let ev = out
        .iter()
        .position(|o| matches!(o, Output::Event { event: SessionEvent::EStop { reason }, .. } if reason == "button"))
        .expect("an e-stop event");
    // The very next command holds for the stop.
    let next = out[ev..]
        .iter()
        .find_map(|o| match o {
            Output::Step { step, .. } => Some(step),
            _ => None,
        })
        .unwrap();
    assert_eq!(
        next.command.positions[0] as u64 * 10,
        20,
        "the slot after the stop"
    );
    let calls = r.calls.lock().unwrap().clone();
    let with_input = calls.iter().find(|c| c.1 == Some(1040)).unwrap();
    assert_eq!(
        with_input.2,
        Some(HoldKind::EStop),
        "the input's command holds"
    );
    assert!(calls
        .iter()
        .filter(|c| c.0.index >= 2)
        .all(|c| c.2 == Some(HoldKind::EStop)));
    // Resume releases it.
    r.control.send(Control::Resume).await.unwrap();
    tokio::time::sleep(Duration::from_millis(20)).await;
    assert!(events(&drain(&mut r.out)).contains(&&SessionEvent::Resumed));
    assert!(r.latch.get().is_none());
    r.task.abort();
}

#[tokio::test(start_paused = true)]
async fn the_watchdog_holds_at_the_steady_rate_and_input_releases_it() {
    let mut r = rig(config(), 10_000, false);
    tokio::time::sleep(Duration::from_millis(5)).await;
    r.mailbox.put(input(1001));
    tokio::time::sleep(Duration::from_millis(500)).await;
    let out = drain(&mut r.out);
    let watchdog_events = events(&out)
        .into_iter()
        .filter(|e| **e == SessionEvent::Watchdog)
        .count();
    assert_eq!(watchdog_events, 1, "told once");
    let calls = r.calls.lock().unwrap().clone();
    let first_hold = calls
        .iter()
        .find(|c| c.2 == Some(HoldKind::Watchdog))
        .unwrap();
    // The input was perceived at 6 ms: holds from its 100 ms timeout, to the period.
    assert_eq!(first_hold.0.index, 11, "{first_hold:?}");
    assert!(calls[10..].iter().all(|c| c.2 == Some(HoldKind::Watchdog)));
    assert_eq!(steps(&out).len(), 50, "a command every period all along");
    r.mailbox.put(input(2001));
    tokio::time::sleep(Duration::from_millis(30)).await;
    let calls = r.calls.lock().unwrap().clone();
    assert!(
        calls.iter().rev().take(2).all(|c| c.2.is_none()),
        "released"
    );
    r.task.abort();
}

#[tokio::test(start_paused = true)]
async fn refused_inputs_and_states_are_told_and_a_divergence_latches() {
    let mut r = rig(config(), 10_000, false);
    r.mailbox.put(input(900_001));
    let state = |p: f64| MeasuredState {
        positions: vec![p],
        velocities: vec![0.0],
        time_us: 0,
    };
    r.control
        .send(Control::State(state(f64::NAN)))
        .await
        .unwrap();
    r.control.send(Control::State(state(2.0))).await.unwrap();
    tokio::time::sleep(Duration::from_millis(30)).await;
    let out = drain(&mut r.out);
    let ev = events(&out);
    assert!(ev.iter().any(
        |e| matches!(e, SessionEvent::InputRejected { message } if message.contains("bad input"))
    ));
    assert!(ev.iter().any(|e| matches!(e, SessionEvent::InputRejected { message } if message.contains("state.positions[0]"))));
    assert!(ev.contains(&&SessionEvent::TrackingError {
        detail: "diverged".into()
    }));
    assert_eq!(r.latch.get().unwrap().kind, StopKind::TrackingError);
    // Resume refused by the driver (no fresh state): still latched, and told.
    r.control.send(Control::Resume).await.unwrap();
    tokio::time::sleep(Duration::from_millis(20)).await;
    let ev = drain(&mut r.out);
    assert!(events(&ev).iter().any(
        |e| matches!(e, SessionEvent::InputRejected { message } if message.contains("resume"))
    ));
    assert!(r.latch.get().is_some());
    let calls = r.calls.lock().unwrap().clone();
    assert_eq!(calls.last().unwrap().2, Some(HoldKind::TrackingError));
    r.task.abort();
}

#[tokio::test(start_paused = true)]
async fn a_client_that_does_not_read_is_let_go() {
    let r = rig(config(), 8, false);
    let ended = tokio::time::timeout(Duration::from_secs(5), r.task)
        .await
        .unwrap()
        .unwrap();
    assert_eq!(ended, Ended::SlowReader);
}

#[tokio::test(start_paused = true)]
async fn idle_sessions_end_and_takeover_ends_the_holder() {
    let mut c = config();
    c.idle_timeout = Duration::from_millis(300);
    let mut r = rig(c, 10_000, false);
    let ended = r.task.await.unwrap();
    assert_eq!(ended, Ended::IdleTimeout);
    assert!(events(&drain(&mut r.out)).contains(&&SessionEvent::IdleTimeout));

    let mut r = rig(config(), 10_000, false);
    tokio::time::sleep(Duration::from_millis(30)).await;
    r.displaced.cancel();
    let ended = r.task.await.unwrap();
    assert_eq!(ended, Ended::TakenOver { by: "bob".into() });
    assert!(events(&drain(&mut r.out)).contains(&&SessionEvent::TakenOver { by: "bob".into() }));
}

#[tokio::test(start_paused = true)]
async fn shutdown_sends_a_final_hold_and_a_closed_client_ends_the_session() {
    let mut r = rig(config(), 10_000, false);
    tokio::time::sleep(Duration::from_millis(30)).await;
    r.shutdown.cancel();
    assert_eq!(r.task.await.unwrap(), Ended::Shutdown);
    let out = drain(&mut r.out);
    assert!(events(&out).contains(&&SessionEvent::Shutdown));
    assert_eq!(
        r.calls.lock().unwrap().last().unwrap().2,
        Some(HoldKind::Shutdown)
    );

    let r = rig(config(), 10_000, false);
    r.control
        .send(Control::Closed(Some("wire".into())))
        .await
        .unwrap();
    assert_eq!(r.task.await.unwrap(), Ended::ClientLeft);
}

/// A driver over the real governor: targets come from percepts (teleports included), and
/// every step is governed with the slot's interval.
struct Governed {
    governor: crate::safety::governor::Governor,
    target: f64,
}

impl Driver for Governed {
    type Perceiver = ();
    type Percept = f64;

    fn perceive(_: (), input: SessionInput, _: Instant) -> BoxFuture<Perceived<Self>> {
        Box::pin(async move {
            let c = input.capture_us();
            // Perception takes 1–20 ms; the target is in the capture time's low digits.
            tokio::time::sleep(Duration::from_millis(1 + c % 20)).await;
            ((), Ok((c / 100 % 1000) as f64 / 1000.0 * 6.0 - 3.0))
        })
    }

    fn command(&mut self, slot: &Slot, percept: Option<f64>, hold: Option<HoldKind>) -> Step {
        if let Some(t) = percept {
            self.target = t;
        }
        let out = self
            .governor
            .step(&[self.target], &[hold.is_none()], slot.dt);
        let mut step = Fake::default().command(slot, None, hold);
        step.command.positions = out.state.positions;
        step.command.velocities = out.state.velocities;
        step
    }

    fn measured(&mut self, _: MeasuredState, _: u64) -> Result<Option<String>, String> {
        Ok(None)
    }

    fn resume(&mut self, _: u64) -> Result<(), String> {
        Ok(())
    }
}

/// The stream the loop sends over the real governor for `inputs` (gap ms, target, action:
/// 0 e-stop, 1 resume, else an input).
fn sent_stream(
    inputs: &[(u64, u64, u8)],
    limits: crate::safety::governor::JointLimits,
) -> Vec<(u64, f64)> {
    use crate::safety::governor::GovernorOptions;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .start_paused(true)
        .build()
        .unwrap();
    rt.block_on(async {
        let mailbox = Arc::new(Mailbox::default());
        let latch = Arc::new(Latch::default());
        let (control, control_rx) = mpsc::channel::<Control<String>>(16);
        let (out_tx, mut out) = mpsc::channel(1 << 16);
        let parts = Parts {
            driver: Governed {
                governor: crate::safety::governor::Governor::new(
                    vec![limits],
                    GovernorOptions::default(),
                    &crate::safety::governor::JointState::at_rest(vec![0.0]),
                ),
                target: 0.0,
            },
            perceiver: (),
            mailbox: mailbox.clone(),
            control: control_rx,
            latch: latch.clone(),
            out: out_tx,
            shutdown: CancellationToken::new(),
            displaced: CancellationToken::new(),
            displaced_by: Box::new(String::new),
            operator: Arc::new(crate::teleop::operator::Desk::new(
                "robot",
                latch.clone(),
                false,
                None,
            ))
            .connect("controller", "fake", vec!["j".into()]),
            metrics: Arc::new(Metrics::new(&[])),
        };
        let task = tokio::spawn(run(parts, config()));
        for (k, (gap, target, action)) in inputs.iter().enumerate() {
            tokio::time::sleep(Duration::from_millis(*gap)).await;
            match action {
                0 => {
                    latch.set(StopKind::EStop, "prop");
                }
                1 => control.send(Control::Resume).await.unwrap(),
                _ => {
                    mailbox.put(input(k as u64 * 100_000 + target * 100 + 1));
                }
            }
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        task.abort();
        let mut sent = Vec::new();
        while let Ok(o) = out.try_recv() {
            if let Output::Step { step, .. } = o {
                sent.push((step.execute_at_us, step.command.positions[0]));
            }
        }
        sent
    })
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]

    /// From the sent stream alone (positions and execution times): within the position,
    /// velocity, acceleration and jerk limits whatever the input timing (2–200 ms gaps),
    /// teleporting targets, e-stops and their release.
    #[test]
    fn the_sent_stream_keeps_the_limits_under_irregular_input(
        inputs in proptest::collection::vec((2u64..=200, 0u64..1000, 0u8..20), 5..60),
    ) {
        use crate::safety::governor::JointLimits;
        let limits = JointLimits {
            lower: -3.0,
            upper: 3.0,
            velocity: 2.0,
            acceleration: 5.0,
            jerk: 100.0,
            stop_deceleration: 8.0,
        };
        let sent = sent_stream(&inputs, limits);
        proptest::prop_assert!(sent.len() > 10);
        // From the anchor: at rest at 0, one period before the first command.
        let mut sent = sent;
        sent.insert(0, (sent[0].0 - 10_000, 0.0));
        let (mut v_prev, mut a_prev) = (0.0, 0.0);
        for w in sent.windows(2) {
            let dt = (w[1].0 - w[0].0) as f64 * 1e-6;
            proptest::prop_assert!(dt > 0.0);
            let q = w[1].1;
            proptest::prop_assert!(q.is_finite() && (limits.lower..=limits.upper).contains(&q));
            let v = (w[1].1 - w[0].1) / dt;
            proptest::prop_assert!(v.abs() <= limits.velocity + 1e-9, "v {v}");
            let a = (v - v_prev) / dt;
            proptest::prop_assert!(a.abs() <= limits.acceleration + 1e-6, "a {a}");
            proptest::prop_assert!(((a - a_prev) / dt).abs() <= limits.jerk * (1.0 + 1e-6) + 1e-6,
                "j {}", (a - a_prev) / dt);
            (v_prev, a_prev) = (v, a);
        }
    }
}

#[path = "run_operator_tests.rs"]
mod operator;
