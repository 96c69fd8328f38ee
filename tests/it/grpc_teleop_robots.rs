//! Robot sessions over real sockets, real server, real models: the measured state at the
//! start (required, checked), a reconnect starting within one control step of it, the
//! e-stop latch across a reconnect, one controller per robot (refusal naming the holder,
//! takeover when allowed), StopAll, idle sessions and capped fields, a client that does not
//! read, and the sent stream's limits (positions and execution times) under irregular
//! input timing.

use crate::common;
use crate::teleop_support::{
    at_home, check_limits, config, config_as, has, keypoints, open, patient, robot, started, Stream,
};

use std::time::{Duration, Instant};

use pb::teleop_reply::Msg as Reply;
use pb::teleop_request::Msg;
use posebridge::api::grpc::pb;
use tonic::Code;

use pb::session_event::Kind;

fn field(e: &tonic::Status) -> String {
    e.metadata()
        .get("posebridge-field")
        .map(|v| v.to_str().unwrap().to_string())
        .unwrap_or_default()
}

fn state(positions: Vec<f64>, velocities: Vec<f64>) -> pb::TeleopRequest {
    pb::TeleopRequest {
        msg: Some(Msg::State(pb::RobotState {
            positions,
            velocities,
            time_us: 0,
        })),
    }
}

fn estop(reason: &str) -> pb::TeleopRequest {
    pb::TeleopRequest {
        msg: Some(Msg::Estop(pb::EStop {
            reason: reason.into(),
        })),
    }
}

fn resume() -> pb::TeleopRequest {
    pb::TeleopRequest {
        msg: Some(Msg::Resume(pb::Resume {})),
    }
}

async fn start(server: &common::FullServer, c: pb::TeleopRequest) -> (Stream, pb::SessionStarted) {
    let mut s = open(server, c).await.unwrap();
    let Reply::Started(st) = s.next().await else {
        panic!("SessionStarted first")
    };
    (s, st)
}

/// Waits for the stream to end; its final status, if it ended with one.
async fn ended(s: &mut Stream) -> Option<tonic::Status> {
    loop {
        match tokio::time::timeout(Duration::from_secs(20), s.rx.message())
            .await
            .expect("the stream ends")
        {
            Ok(Some(_)) => continue,
            Ok(None) => return None,
            Err(status) => return Some(status),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_needs_the_measured_state_and_a_bad_one_is_refused_naming_the_field() {
    let server = common::serve_all(common::test_config(), true).await;
    let bare = pb::TeleopRequest {
        msg: Some(Msg::Config(pb::SessionConfig {
            robot: "ur5e".into(),
            ..Default::default()
        })),
    };
    let e = open(&server, bare.clone()).await.err().unwrap();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert_eq!(field(&e), "config.robot_state");
    let home = at_home("ur5e");
    let ur5e = robot("ur5e");
    let cases = [
        (
            pb::RobotState {
                positions: home.positions[..5].to_vec(),
                ..home.clone()
            },
            "config.robot_state.positions",
        ),
        (
            pb::RobotState {
                velocities: vec![],
                ..home.clone()
            },
            "config.robot_state.velocities",
        ),
        (
            pb::RobotState {
                positions: {
                    let mut p = home.positions.clone();
                    p[1] = ur5e.model.joints[1].upper + 0.01;
                    p
                },
                ..home.clone()
            },
            "config.robot_state.positions[1]",
        ),
        (
            pb::RobotState {
                velocities: vec![0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0],
                ..home.clone()
            },
            "config.robot_state.velocities[1]",
        ),
    ];
    for (bad, expected) in cases {
        let e = open(&server, config_as("ur5e", "t", bad))
            .await
            .err()
            .unwrap();
        assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
        assert_eq!(field(&e), expected, "{}", e.message());
    }
    // Nothing was claimed by the refusals: a good session starts.
    let mut s = started(&server, "ur5e").await;
    // A bad report on the stream is refused, naming its field, and changes nothing.
    s.send(state(vec![0.0; 6], vec![0.0; 3])).await;
    let r = s.rejection().await;
    assert!(r.contains("state.velocities"), "{r}");
    drop(s);

    // A server that allows a start from home (simulation) starts without it.
    let mut c = common::test_config();
    c.teleop.allow_home_start = true;
    let sim = common::serve_all(c, true).await;
    let (mut s, _) = start(&sim, bare).await;
    let (c, _) = s.any_command().await;
    assert_eq!(c.positions, home.positions);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reconnect_starts_within_one_control_step_of_the_measured_state() {
    let server = common::serve_all(common::test_config(), true).await;
    let ur5e = robot("ur5e");
    let mut s = started(&server, "ur5e").await;
    for i in 0..20u64 {
        s.send(keypoints(-0.45 + 0.01 * i as f32, i + 1)).await;
        s.command().await;
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let (last, _) = s.any_command().await;
    drop(s);
    // The robot went on somewhat: it is 0.3 rad away on shoulder_lift, still moving.
    let mut measured = last.positions.clone();
    measured[1] = (measured[1] + 0.3).min(ur5e.model.joints[1].upper - 0.2);
    let velocities = vec![0.0, 0.5, 0.0, 0.0, 0.0, 0.0];
    let reconnect = || {
        config_as(
            "ur5e",
            "test",
            pb::RobotState {
                positions: measured.clone(),
                velocities: velocities.clone(),
                time_us: 0,
            },
        )
    };
    // The old session may take a moment to notice its client left.
    let t = Instant::now();
    let mut s = loop {
        match open(&server, reconnect()).await {
            Ok(s) => break s,
            Err(e) if e.code() == Code::AlreadyExists && t.elapsed() < Duration::from_secs(5) => {
                tokio::time::sleep(Duration::from_millis(20)).await
            }
            Err(e) => panic!("{e:?}"),
        }
    };
    s.send(keypoints(-0.25, 100)).await;
    let (first, _) = s.any_command().await;
    let dt = 0.01;
    for (i, j) in ur5e.model.joints.iter().enumerate() {
        let step = (first.positions[i] - measured[i]).abs();
        let bound = (velocities[i].abs() + ur5e.config.acceleration[i] * dt) * dt;
        assert!(
            step <= bound + 1e-9,
            "{}: first command {:.4} rad from the measured state (bound {bound:.4})",
            j.name,
            step
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_estop_latch_survives_a_reconnect_until_a_resume_with_a_fresh_state() {
    let server = common::serve_all(common::test_config(), true).await;
    let mut s = started(&server, "ur5e").await;
    s.send(keypoints(-0.3, 1)).await;
    s.command().await;
    s.send(estop("pedal")).await;
    s.until("estop").await;
    drop(s);
    let t = Instant::now();
    let (mut s, st) = loop {
        match open(&server, config("ur5e")).await {
            Ok(mut s) => {
                let Reply::Started(st) = s.next().await else {
                    panic!()
                };
                break (s, st);
            }
            Err(e) if e.code() == Code::AlreadyExists && t.elapsed() < Duration::from_secs(5) => {
                tokio::time::sleep(Duration::from_millis(20)).await
            }
            Err(e) => panic!("{e:?}"),
        }
    };
    assert!(st.estopped, "still latched after the reconnect");
    let e = s.event(Kind::Estop).await;
    assert_eq!(e.detail, "pedal");
    for i in 2..6 {
        s.send(keypoints(-0.1, i)).await;
        let (c, _) = s.command().await;
        assert!(has(&c, "estop") && has(&c, "held"), "{:?}", c.status);
    }
    // The start's state is too old by now (max_state_age_ms 250): resume is refused.
    tokio::time::sleep(Duration::from_millis(300)).await;
    s.send(resume()).await;
    let r = s.rejection().await;
    assert!(r.contains("resume") && r.contains("state"), "{r}");
    let home = at_home("ur5e");
    s.send(state(home.positions.clone(), home.velocities.clone()))
        .await;
    s.send(resume()).await;
    s.event(Kind::Resumed).await;
    s.send(keypoints(-0.1, 10)).await;
    let (c, _) = s.command().await;
    assert!(!has(&c, "estop"), "{:?}", c.status);
    assert!(
        has(&c, "engaging"),
        "re-engaging from the measured state: {:?}",
        c.status
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_controller_is_refused_naming_the_holder_and_takes_over_when_allowed() {
    let mut cfg = common::test_config();
    cfg.teleop.allow_takeover = true;
    let server = common::serve_all(cfg, true).await;
    let (mut a, _) = start(&server, config_as("ur5e", "alice", at_home("ur5e"))).await;
    let e = open(&server, config_as("ur5e", "bob", at_home("ur5e")))
        .await
        .err()
        .unwrap();
    assert_eq!(e.code(), Code::AlreadyExists);
    assert!(
        e.message()
            .contains("robot ur5e is held by client \"alice\"")
            && e.message().contains(" since 20"),
        "{}",
        e.message()
    );
    // Another robot_id of the same type is another robot.
    let mut other = config_as("ur5e", "bob", at_home("ur5e"));
    if let Some(Msg::Config(c)) = &mut other.msg {
        c.robot_id = "ur5e-2".into();
    }
    let (_b2, st) = start(&server, other).await;
    assert_eq!(st.config.unwrap().robot_id, "ur5e-2");
    // Taking over: alice is told and her stream ends; bob drives.
    let mut take = config_as("ur5e", "bob", at_home("ur5e"));
    if let Some(Msg::Config(c)) = &mut take.msg {
        c.take_over = true;
    }
    let (mut b, _) = start(&server, take).await;
    let ev = a.event(Kind::TakenOver).await;
    assert!(ev.detail.contains("bob"), "{}", ev.detail);
    assert!(ended(&mut a).await.is_none());
    b.send(keypoints(-0.3, 1)).await;
    b.command().await;

    // A server that does not allow it refuses the takeover.
    let strict = common::serve_all(common::test_config(), true).await;
    let (_a, _) = start(&strict, config_as("ur5e", "alice", at_home("ur5e"))).await;
    let mut take = config_as("ur5e", "bob", at_home("ur5e"));
    if let Some(Msg::Config(c)) = &mut take.msg {
        c.take_over = true;
    }
    let e = open(&strict, take).await.err().unwrap();
    assert_eq!(e.code(), Code::AlreadyExists);
    assert!(e.message().contains("does not allow"), "{}", e.message());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stop_all_latches_every_robot() {
    use pb::inference_client::InferenceClient;
    let server = common::serve_all(common::test_config(), true).await;
    let mut a = started(&server, "ur5e").await;
    let (mut b, _) = start(&server, patient(config("so101"))).await;
    a.send(keypoints(-0.3, 1)).await;
    a.command().await;
    let mut unary = InferenceClient::connect(server.grpc_url()).await.unwrap();
    let e = unary
        .stop_all(pb::StopAllRequest {
            reason: "x".repeat(300),
        })
        .await
        .err()
        .unwrap();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert_eq!(field(&e), "reason");
    let r = unary
        .stop_all(pb::StopAllRequest {
            reason: "fire drill".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.robot_ids, ["so101", "ur5e"]);
    for s in [&mut a, &mut b] {
        let e = s.event(Kind::Estop).await;
        assert_eq!(e.detail, "fire drill");
        let (c, _) = s.until("estop").await;
        assert!(has(&c, "held"));
    }
    let text = reqwest::get(format!("http://{}/metrics", server.http))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(
        text.contains("posebridge_grpc_requests_total{code=\"ok\",method=\"StopAll\"} 1"),
        "counted"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_sessions_end_long_fields_are_refused_and_a_non_reader_is_let_go() {
    let mut cfg = common::test_config();
    cfg.teleop.idle_timeout_ms = 1000;
    let server = common::serve_all(cfg, true).await;
    let e = open(
        &server,
        config_as("ur5e", &"c".repeat(129), at_home("ur5e")),
    )
    .await
    .err()
    .unwrap();
    assert_eq!(field(&e), "config.client_id");
    // An oversized e-stop reason still stops, without the reason, and is refused.
    let mut s = started(&server, "ur5e").await;
    s.send(estop(&"r".repeat(1000))).await;
    let r = s.rejection().await;
    assert!(r.contains("estop.reason") && r.contains("latched"), "{r}");
    s.until("estop").await;
    // No valid input for the idle timeout: told, and the stream ends.
    s.event(Kind::IdleTimeout).await;
    assert!(ended(&mut s).await.is_none());
    // A client that never reads: its session ends once the buffers are full.
    let gauge = || server.metrics.teleop_sessions.get();
    let t = Instant::now();
    while gauge() != 0 && t.elapsed() < Duration::from_secs(5) {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let deaf = open(&server, patient(config("so101"))).await.unwrap();
    for i in 0..20 {
        deaf.send(pb::TeleopRequest {
            msg: Some(Msg::Heartbeat(pb::Heartbeat { client_time_us: i })),
        })
        .await;
    }
    assert_eq!(gauge(), 1);
    let t = Instant::now();
    while gauge() != 0 && t.elapsed() < Duration::from_secs(30) {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(
        gauge(),
        0,
        "ended although its client keeps the stream open"
    );
    drop(deaf);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_sent_stream_keeps_the_limits_under_irregular_input_timing() {
    let server = common::serve_all(common::test_config(), true).await;
    let mut s = started(&server, "ur5e").await;
    let tx = s.tx.clone();
    let reader = tokio::spawn(async move {
        let mut commands = Vec::new();
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(4) {
            let (c, _) = s.any_command().await;
            commands.push(c);
        }
        commands
    });
    // Irregular gaps (2–200 ms); the wrist sweeps, oscillates, and teleports now and then.
    let mut x: u64 = 0x9E3779B97F4A7C15;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let t = Instant::now();
    let mut i = 0u64;
    while t.elapsed() < Duration::from_millis(3500) {
        i += 1;
        let r = next();
        let wrist = match r % 10 {
            0 => -0.6,
            1 => 0.1,
            _ => -0.3 + 0.15 * (i as f32 * 0.7).sin(),
        };
        tx.send(keypoints(wrist, i)).await.unwrap();
        tokio::time::sleep(Duration::from_millis(2 + next() % 199)).await;
    }
    let commands = reader.await.unwrap();
    assert!(commands.len() > 300, "{} commands in 4 s", commands.len());
    assert!(commands.iter().filter(|c| c.capture_time_us != 0).count() > 10);
    let (p, v, a, j) = check_limits("ur5e", &commands);
    eprintln!("sent stream worst ratios: velocity {v:.3}, acceleration {a:.3}, jerk {j:.3}");
    assert_eq!(p, 0.0, "within the position limits");
    assert!(
        v <= 1.0 + 1e-9 && a <= 1.0 + 1e-6 && j <= 1.0 + 1e-6,
        "worst ratios to the limits: velocity {v:.3}, acceleration {a:.3}, jerk {j:.3}"
    );
}
