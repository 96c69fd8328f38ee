//! The teleop stream over a real socket: configuration, one command per input in `seq`
//! order, ROI tracking, the newest-input policy under a flood, the watchdog holding at the
//! steady rate, the e-stop latch, refused inputs, disconnect cleanup, the final HOLD on
//! shutdown, and the sequence model filling an occluded elbow from the stream's history.
//! The robot-session tests (measured state, reconnect, one controller, stop-all, the sent
//! stream's limits) are in `grpc_teleop_robots.rs`; the client helpers in
//! `teleop_support.rs`.

use crate::common;
use crate::teleop_support::*;

use std::time::{Duration, Instant};

use pb::teleop_reply::Msg as Reply;
use pb::teleop_request::Msg;
use posebridge::api::grpc::pb;
use tonic::Code;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_get_one_command_each_in_seq_order_and_the_roi_is_tracked() {
    let server = common::serve_all(common::test_config(), true).await;
    let mut s = started_patient(&server, "so101").await;
    let jpeg = common::fixture("astronaut.jpg");
    let mut seqs = Vec::new();
    let mut tracked = Vec::new();
    for i in 1..=5u64 {
        s.send(frame(jpeg.clone(), i * 1000)).await;
        let (c, events) = s.command().await;
        assert_eq!(c.capture_time_us, i * 1000, "the capture time is echoed");
        assert_eq!(c.positions.len(), 6);
        if i == 1 {
            assert!(
                events
                    .iter()
                    .any(|e| e.kind == pb::session_event::Kind::TrackingFound as i32),
                "{events:?}"
            );
        }
        assert!(c.received_time_us <= c.sent_time_us);
        seqs.push(c.seq);
        tracked.push(c.tracked);
    }
    assert!(seqs.windows(2).all(|w| w[0] < w[1]), "{seqs:?}");
    assert_eq!(
        tracked,
        [false, true, true, true, true],
        "the detector runs once"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_processes_the_newest_input_and_drops_the_rest() {
    let server = common::serve_all(common::test_config(), true).await;
    let mut s = started_patient(&server, "so101").await;
    let jpeg = common::fixture("astronaut.jpg");
    let n = 40u64;
    for i in 1..=n {
        s.send(frame(jpeg.clone(), i)).await;
    }
    let mut last = 0;
    let mut seq = 0;
    let mut commands = 0;
    while last != n {
        let (c, _) = s.command().await;
        assert!(
            c.capture_time_us > last,
            "never an older frame after a newer one"
        );
        assert!(
            c.seq > seq,
            "seq increases (commands between inputs take some)"
        );
        seq = c.seq;
        last = c.capture_time_us;
        commands += 1;
        if last == n {
            assert!(c.dropped_inputs > 0, "frames were dropped");
            assert_eq!(
                c.dropped_inputs + commands,
                n,
                "each frame processed or dropped"
            );
        }
    }
    assert!(commands < n, "{commands} commands for {n} frames");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_watchdog_holds_within_the_timeout_plus_a_tick_and_fresh_input_resumes() {
    let server = common::serve_all(common::test_config(), true).await;
    let mut s = started(&server, "ur5e").await;
    // Moving: inputs every 33 ms for a while, the wrist sweeping.
    let mut last = None;
    for i in 0..15 {
        s.send(keypoints(-0.25 + 0.01 * i as f32, i + 1)).await;
        let (c, _) = s.command().await;
        assert!(!has(&c, "watchdog"));
        last = Some((Instant::now(), c));
        tokio::time::sleep(Duration::from_millis(33)).await;
    }
    let (_, c_last) = last.unwrap();
    assert!(c_last.velocities.iter().any(|v| *v != 0.0), "moving");
    // Input stops. Commands go on every period; the first HOLD comes hold_timeout (100 ms)
    // after the last input was perceived, within one period (10 ms), plus scheduling slack
    // on a shared machine. Measured on the server's clock: from the last input's receipt.
    let (hold, events) = s.until("watchdog").await;
    let waited = Duration::from_micros(hold.sent_time_us - c_last.received_time_us);
    let perceived = Duration::from_secs_f64(c_last.latency.unwrap().total / 1e3);
    assert!(has(&hold, "held"), "{:?}", hold.status);
    assert!(events
        .iter()
        .any(|e| e.kind == pb::session_event::Kind::Watchdog as i32));
    assert!(
        waited >= Duration::from_millis(100)
            && waited <= Duration::from_millis(100 + 10 + 40) + perceived,
        "HOLD {waited:?} after the last input arrived (its command took {perceived:?})"
    );
    // It brakes within the robot's stop deceleration (UR5e: 8 and 16 rad/s²) over the
    // execution times' intervals, to rest.
    let accel = robot("ur5e").stop_deceleration;
    let mut previous = hold.clone();
    loop {
        let (c, _) = s.any_command().await;
        assert!(has(&c, "watchdog"), "{:?}", c.status);
        let gap = c.execute_at_us - previous.execute_at_us;
        assert!(
            gap > 0 && gap % 10_000 == 0,
            "whole periods apart: {gap} µs"
        );
        let dt = gap as f64 * 1e-6;
        for ((a, b), lim) in previous.velocities.iter().zip(&c.velocities).zip(&accel) {
            assert!(
                (a - b).abs() <= lim * dt + 1e-9,
                "decelerating within limits"
            );
        }
        previous = c;
        if previous.velocities.iter().all(|x| *x == 0.0) {
            break;
        }
    }
    // At rest, holding: holds keep coming at the steady rate (a slot is skipped only
    // when the server falls behind by more than the execution delay), not moving.
    let first_at = previous.execute_at_us;
    for _ in 0..20 {
        let (c, _) = s.any_command().await;
        assert_eq!(c.positions, previous.positions);
        let gap = c.execute_at_us - previous.execute_at_us;
        assert!(gap > 0 && gap % 10_000 == 0, "{gap} µs");
        assert!(has(&c, "watchdog"));
        previous = c;
    }
    // The schedule keeps to the clock: never further ahead than the execution delay and a
    // period.
    assert!(previous.execute_at_us - first_at >= 200_000);
    let now_us = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64;
    assert!(previous.execute_at_us <= now_us + 20_000 + 10_000);
    s.send(keypoints(-0.2, 99)).await;
    let (c, _) = s.command().await;
    assert!(!has(&c, "watchdog"), "fresh input resumes: {:?}", c.status);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_estop_latches_until_resume() {
    let server = common::serve_all(common::test_config(), true).await;
    let mut s = started(&server, "ur5e").await;
    s.send(keypoints(-0.25, 1)).await;
    s.command().await;
    s.send(pb::TeleopRequest {
        msg: Some(Msg::Estop(pb::EStop {
            reason: "operator button".into(),
        })),
    })
    .await;
    let (c, events) = s.until("estop").await;
    assert!(has(&c, "estop"), "{:?}", c.status);
    let e = events
        .iter()
        .find(|e| e.kind == pb::session_event::Kind::Estop as i32)
        .expect("an ESTOP event");
    assert_eq!(e.detail, "operator button");
    // Inputs keep coming: still stopped.
    for i in 2..6 {
        s.send(keypoints(-0.1, i)).await;
        let (c, _) = s.command().await;
        assert!(has(&c, "estop") && has(&c, "held"), "{:?}", c.status);
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // Resume needs a fresh measured state.
    let home = at_home("ur5e");
    s.send(pb::TeleopRequest {
        msg: Some(Msg::State(home)),
    })
    .await;
    s.send(pb::TeleopRequest {
        msg: Some(Msg::Resume(pb::Resume {})),
    })
    .await;
    loop {
        match s.next().await {
            Reply::Event(e) if e.kind == pb::session_event::Kind::Resumed as i32 => break,
            _ => {}
        }
    }
    s.send(keypoints(-0.1, 10)).await;
    let (c, _) = s.command().await;
    assert!(!has(&c, "estop"), "{:?}", c.status);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_first_messages_and_bad_inputs_are_refused() {
    let mut cfg = common::test_config();
    cfg.server.max_body_bytes = 256 << 10;
    let server = common::serve_all(cfg, true).await;
    // Not a config first.
    let e = open(&server, keypoints(-0.2, 1)).await.err().unwrap();
    assert_eq!(e.code(), Code::InvalidArgument);
    // Out of the server's bounds.
    let mut c = config("ur5e");
    if let Some(Msg::Config(c)) = &mut c.msg {
        c.hold_timeout_ms = 5000;
    }
    let e = open(&server, c).await.err().unwrap();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert_eq!(
        e.metadata().get("posebridge-field").unwrap(),
        "config.hold_timeout_ms"
    );
    // An unknown robot.
    let e = open(&server, config_as("ur6", "t", pb::RobotState::default()))
        .await
        .err()
        .unwrap();
    assert_eq!(e.code(), Code::NotFound);

    // Bad inputs are rejected as events and the stream goes on.
    let mut s = started(&server, "ur5e").await;
    let mut bad = keypoints(-0.2, 1);
    if let Some(Msg::Keypoints(k)) = &mut bad.msg {
        k.keypoints[5].z = f32::INFINITY;
    }
    // One at a time: back to back, the newer input would replace the older unprocessed.
    s.send(bad).await;
    let mut rejected = vec![s.rejection().await];
    s.send(pb::TeleopRequest {
        msg: Some(Msg::Frame(pb::FrameInput {
            image: Some(pb::Image {
                data: Some(pb::image::Data::Raw(pb::RawImage {
                    width: 100,
                    height: 100,
                    rgb: vec![0; 10],
                })),
            }),
            capture_time_us: 2,
        })),
    })
    .await;
    rejected.push(s.rejection().await);
    assert!(rejected[0].contains("keypoints[5].z"), "{rejected:?}");
    assert!(rejected[1].contains("needs 30000 bytes"), "{rejected:?}");
    s.send(keypoints(-0.2, 3)).await;
    let (c, _) = s.command().await;
    assert_eq!(c.capture_time_us, 3, "still serving");
    // An oversized frame ends the stream with an error status.
    s.send(frame(vec![0xFF; 300 << 10], 4)).await;
    let end = loop {
        match tokio::time::timeout(Duration::from_secs(10), s.rx.message())
            .await
            .unwrap()
        {
            Ok(Some(_)) => continue,
            Ok(None) => panic!("closed without a status"),
            Err(status) => break status,
        }
    };
    assert!(
        matches!(end.code(), Code::OutOfRange | Code::ResourceExhausted),
        "{end:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_leaving_ends_its_session_and_frees_it() {
    let server = common::serve_all(common::test_config(), true).await;
    let gauge = || server.metrics.teleop_sessions.get();
    let mut streams = Vec::new();
    for k in 0..3 {
        let mut c = config("so101");
        if let Some(Msg::Config(c)) = &mut c.msg {
            c.robot_id = format!("so101-{k}");
        }
        let mut s = open(&server, c).await.unwrap();
        s.send(keypoints(-0.2, 1)).await;
        s.command().await;
        streams.push(s);
    }
    assert_eq!(gauge(), 3);
    drop(streams);
    let t = Instant::now();
    while gauge() != 0 && t.elapsed() < Duration::from_secs(5) {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(gauge(), 0, "every session's tasks ended");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_sends_a_final_hold_then_closes() {
    let server = common::serve_all(common::test_config(), true).await;
    let mut s = started(&server, "ur5e").await;
    s.send(keypoints(-0.25, 1)).await;
    s.command().await;
    server.shutdown.cancel();
    let shutdown = pb::session_event::Kind::Shutdown as i32;
    let (c, events) = loop {
        let (c, events) = s.any_command().await;
        if events.iter().any(|e| e.kind == shutdown) {
            break (c, events);
        }
    };
    assert!(
        has(&c, "held") || c.velocities.iter().all(|v| *v == 0.0),
        "{:?}",
        c.status
    );
    assert!(events
        .iter()
        .any(|e| e.kind == pb::session_event::Kind::Shutdown as i32));
    let end = tokio::time::timeout(Duration::from_secs(10), s.rx.message())
        .await
        .unwrap();
    assert!(matches!(end, Ok(None)), "{end:?}");
    let done = tokio::time::timeout(Duration::from_secs(10), server.done).await;
    assert!(matches!(done, Ok(Ok(Ok(())))), "the server stopped cleanly");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_commands_a_robot_hand_and_tracks_the_hand() {
    let server = common::serve_all(common::test_config(), true).await;
    let mut s = open(
        &server,
        pb::TeleopRequest {
            msg: Some(Msg::Config(pb::SessionConfig {
                robot: "so101".into(),
                robot_state: Some(at_home("so101")),
                hand_robot: "hand12".into(),
                hold_timeout_ms: 1000,
                ..Default::default()
            })),
        },
    )
    .await
    .unwrap();
    let Reply::Started(st) = s.next().await else {
        panic!("SessionStarted first")
    };
    assert_eq!(st.config.unwrap().hand_mode, "vector", "the default");
    // nocurl.jpg shows the person's right hand (MediaPipe's label on an unmirrored photo:
    // Left), and no body: the palm detector finds it, then the hand ROI is tracked.
    let photo = std::fs::read(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/hands/nocurl.jpg"
    ))
    .unwrap();
    let mut tracked = Vec::new();
    let mut last = None;
    let mut first = None;
    for i in 1..=4 {
        s.send(frame(photo.clone(), i)).await;
        let (c, _) = s.command().await;
        let hand = c.hand.clone().expect("a hand command");
        assert_eq!(hand.robot, "hand12");
        assert_eq!(hand.positions.len(), 12);
        tracked.push(c.hand_tracked);
        first.get_or_insert_with(|| hand.clone());
        last = Some(hand);
    }
    assert_eq!(
        tracked,
        [false, true, true, true],
        "the hand ROI is tracked after the first"
    );
    let (first, hand) = (first.unwrap(), last.unwrap());
    assert_ne!(first.positions, hand.positions, "the hand moves: {hand:?}");
    // The e-stop holds the hand too.
    s.send(pb::TeleopRequest {
        msg: Some(Msg::Estop(pb::EStop { reason: "x".into() })),
    })
    .await;
    let (c, _) = s.until("estop").await;
    assert!(c.hand.unwrap().status.iter().any(|st| st == "estop"));
    // A bad hand config is refused.
    let bad = pb::TeleopRequest {
        msg: Some(Msg::Config(pb::SessionConfig {
            robot: "so101".into(),
            robot_state: Some(at_home("so101")),
            hand_robot: "hand12".into(),
            hand_side: "middle".into(),
            ..Default::default()
        })),
    };
    let e = open(&server, bad).await.err().unwrap();
    assert_eq!(
        e.metadata().get("posebridge-field").unwrap(),
        "config.hand_side"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn max_rate_limits_processing_and_keeps_the_newest_input() {
    let server = common::serve_all(common::test_config(), true).await;
    let mut c = patient(config("ur5e"));
    if let Some(Msg::Config(c)) = &mut c.msg {
        c.max_rate_hz = 5.0;
    }
    let mut s = open(&server, c).await.unwrap();
    let Reply::Started(st) = s.next().await else {
        panic!("SessionStarted first")
    };
    assert_eq!(st.config.unwrap().max_rate_hz, 5.0);
    // 20 inputs over a second, 50 ms apart: at 5 Hz about 5 are processed.
    let started = Instant::now();
    for i in 1..=20u64 {
        s.send(keypoints(-0.25 + 0.005 * i as f32, i)).await;
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let mut processed = Vec::new();
    while processed.last() != Some(&20) {
        let (c, _) = s.command().await;
        processed.push(c.capture_time_us);
    }
    let elapsed = started.elapsed();
    let n = processed.len() as f64;
    let limit = elapsed.as_secs_f64() * 5.0 + 2.0;
    assert!(
        n <= limit,
        "{n} commands in {elapsed:?} at 5 Hz: {processed:?}"
    );
    assert!(n >= 3.0, "{processed:?}");
    assert!(
        processed.windows(2).all(|w| w[0] < w[1]),
        "newest first, never older"
    );
    // A rate out of bounds is refused.
    let mut c = config("ur5e");
    if let Some(Msg::Config(c)) = &mut c.msg {
        c.max_rate_hz = 1000.0;
    }
    let e = open(&server, c).await.err().unwrap();
    assert_eq!(
        e.metadata().get("posebridge-field").unwrap(),
        "config.max_rate_hz"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_occluded_elbow_in_a_stream_is_filled_by_the_sequence_model() {
    let server = common::serve_all(common::test_config(), true).await;
    let runs = |text: &str, model: &str| {
        common::metric_value(
            text,
            &format!("posebridge_batch_size_count{{model=\"{model}\"}}"),
        )
        .unwrap_or(0.0)
    };
    let metrics = || async {
        reqwest::get(format!("http://{}/metrics", server.http))
            .await
            .unwrap()
            .text()
            .await
            .unwrap()
    };
    let mut s = started_patient(&server, "so101").await;
    // Confident frames: the arm's bones calibrate and its last confident pose is kept.
    for i in 1..=6u64 {
        s.send(keypoints(-0.3, i * 33_000)).await;
        s.command().await;
    }
    let before = metrics().await;
    let mut occluded = right_arm(-0.3);
    for k in &mut occluded {
        if k.name == "right_elbow" {
            k.visibility = Some(0.1);
        }
    }
    s.send(pb::TeleopRequest {
        msg: Some(Msg::Keypoints(pb::KeypointsInput {
            keypoints: occluded,
            capture_time_us: 7 * 33_000,
        })),
    })
    .await;
    s.command().await;
    let after = metrics().await;
    for (model, added) in [("ik_mlp_posebridge_seq", 1.0), ("ik_mlp_posebridge", 0.0)] {
        assert_eq!(
            runs(&after, model) - runs(&before, model),
            added,
            "{model} runs"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_left_right_swap_in_a_stream_is_flagged_on_each_command_it_lasts() {
    let server = common::serve_all(common::test_config(), true).await;
    let mut s = started_patient(&server, "so101").await;
    // Both arms: the right one (which so101 follows) reaching, the left one hanging; with
    // `swap`, the detector has exchanged the arms' labels.
    let both = |swap: bool, t: u64| {
        let k = with_left_arm(right_arm(-0.3), swap);
        pb::TeleopRequest {
            msg: Some(Msg::Keypoints(pb::KeypointsInput {
                keypoints: k,
                capture_time_us: t * 33_000,
            })),
        }
    };
    for (i, swap) in [false, false, false, false, true, true, true, false, false]
        .into_iter()
        .enumerate()
    {
        s.send(both(swap, i as u64 + 1)).await;
        let (c, _) = s.command().await;
        assert_eq!(has(&c, "side_swapped"), swap, "frame {i}: {:?}", c.status);
    }
}
