//! The operator paths (REST and WebSocket) against hostile or broken clients, over real
//! sockets: a refused REST operator holds nothing (no lease, no robot entry); malformed,
//! oversized and flooding WebSocket messages each get a clear answer and cost only their
//! own connection: the robot's controller keeps its commands and the robot is free for
//! the next operator.

use std::time::Duration;

use futures::{SinkExt, StreamExt};
use posebridge::api::http::operator::ws::{MAX_CLIENT_ID, MAX_TEXT_BYTES};
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::Message;

use crate::common;
use crate::operator::{event_of, hello, next_of, post_keypoints, ws, Ws};
use crate::teleop_support::*;

/// Frames and messages at most this big (so oversizing one is cheap).
const LIMIT: usize = 256 << 10;

async fn server() -> common::FullServer {
    let mut c = common::test_config();
    c.server.max_body_bytes = LIMIT;
    c.teleop.max_robots = 3;
    common::serve_all(c, true).await
}

async fn ping(w: &mut Ws, t: u64) {
    let m = json!({"type": "ping", "client_time_us": t}).to_string();
    w.send(Message::text(m)).await.unwrap();
    assert_eq!(
        next_of(w, "pong").await["client_time_us"],
        t,
        "still served"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refused_rest_operator_takes_no_lease_and_no_robot_entry() {
    let server = server().await;
    // More robot ids than the server keeps (max_robots = 3), none with a controller:
    // each 409, and none of them is remembered.
    for i in 0..8 {
        let r = post_keypoints(&server, &format!("ghost-{i}"), 0.0, 1, None).await;
        assert_eq!(r.status(), 409, "ghost-{i}");
        let body: Value = r.json().await.unwrap();
        assert_eq!(body["kind"], "no_controller", "{body}");
    }
    // So real robots still fit, and a refused operator blocks no other: a WebSocket
    // operator attaches to the robot the refused REST request named.
    let mut c = started_patient(&server, "so101").await;
    let mut w = ws(&server, "ghost-0", hello()).await;
    assert_eq!(next_of(&mut w, "attached").await["robot_id"], "ghost-0");
    // With a controller, REST takes its lease and drives the robot; the refused requests
    // before it changed nothing.
    let r = post_keypoints(&server, "so101", -0.2, 9, None).await;
    assert_eq!(r.status(), 200, "{:?}", r.text().await);
    let (cmd, _) = c.command().await;
    assert_eq!(cmd.capture_time_us, 9);
    // A malformed robot id: 422 naming it, before the body is read.
    let r = post_keypoints(&server, "bad%20id", 0.0, 1, None).await;
    assert_eq!(r.status(), 422);
    let body: Value = r.json().await.unwrap();
    assert_eq!(body["field"], "robot_id", "{body}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_websocket_messages_get_clear_errors_and_cost_only_their_connection() {
    let server = server().await;
    // A malformed robot id: refused before the upgrade, a JSON 422 naming it.
    let url = format!("ws://{}/v1/robots/bad%20id/operate", server.http);
    match tokio_tungstenite::connect_async(url).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
            assert_eq!(r.status(), 422);
            let body: Value = serde_json::from_slice(r.body().as_deref().unwrap()).unwrap();
            assert_eq!(body["field"], "robot_id", "{body}");
        }
        other => panic!("expected a 422, got {other:?}"),
    }
    // A client_id too long, or with control characters: refused naming the field.
    for name in [
        "x".repeat(MAX_CLIENT_ID + 1),
        "op\n2025 forged log line".into(),
    ] {
        let h = json!({"type": "hello", "client_id": name});
        let mut w = ws(&server, "so101", h).await;
        let e = next_of(&mut w, "error").await;
        assert_eq!(e["code"], "invalid_argument", "{e}");
        assert_eq!(e["field"], "client_id", "{e}");
    }
    // An oversized hello: refused unparsed.
    let big = json!({"type": "hello", "client_id": "a", "pad": "x".repeat(MAX_TEXT_BYTES)});
    let mut w = ws(&server, "so101", big).await;
    let e = next_of(&mut w, "error").await;
    assert_eq!(e["field"], "hello", "{e}");
    assert!(e["message"].as_str().unwrap().contains("at most"), "{e}");

    let mut c = started_patient(&server, "so101").await;
    // Driving: commands come at the steady rate from here on.
    c.send(keypoints(-0.1, 1)).await;
    c.command().await;
    let commands = drained(c);
    let mut w = ws(&server, "so101", hello()).await;
    next_of(&mut w, "attached").await;
    // Malformed JSON, an unknown type, a short binary frame, an oversized text message, a
    // second hello: each an input_rejected, and the connection goes on.
    let bad: [(Message, &str); 5] = [
        (Message::text("{not json"), "message"),
        (Message::text(r#"{"type":"warp"}"#), "message"),
        (Message::binary(vec![1u8, 2, 3]), "8 bytes"),
        (Message::text("x".repeat(MAX_TEXT_BYTES + 1)), "at most"),
        (Message::text(hello().to_string()), "once"),
    ];
    for (m, says) in bad {
        w.send(m).await.unwrap();
        let e = event_of(&mut w, "input_rejected").await;
        assert!(e["detail"].as_str().unwrap().contains(says), "{says}: {e}");
    }
    ping(&mut w, 1).await;
    // A flood of undecodable frames: newest wins in the session, the connection and the
    // controller's session keep going.
    for i in 0..200u64 {
        let mut f = i.to_le_bytes().to_vec();
        f.extend_from_slice(b"not an image");
        w.send(Message::binary(f)).await.unwrap();
    }
    ping(&mut w, 2).await;
    drive(&mut w, &commands, "after the flood").await;
    // A frame over the limit: a clear error, code 1009, and the robot is free again.
    w.send(Message::binary(vec![0u8; LIMIT + 64]))
        .await
        .unwrap();
    let e = next_of(&mut w, "error").await;
    assert_eq!(e["code"], "too_large", "{e}");
    assert_eq!(e["field"], "message", "{e}");
    let close = tokio::time::timeout(Duration::from_secs(5), async {
        loop {
            match w.next().await {
                Some(Ok(Message::Close(f))) => return f.map(|f| u16::from(f.code)),
                Some(Ok(_)) => {}
                _ => return None,
            }
        }
    })
    .await
    .unwrap();
    assert_eq!(close, Some(1009));
    drop(w);
    let mut next = ws(&server, "so101", hello()).await;
    assert_eq!(next_of(&mut next, "attached").await["robot_id"], "so101");
    drive(&mut next, &commands, "the next operator").await;
}

/// The controller's commands, read by a task as a robot reads them (a session whose
/// client stops reading ends): how many arrived so far.
fn drained(c: Stream) -> std::sync::Arc<std::sync::atomic::AtomicUsize> {
    let n = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let counter = n.clone();
    tokio::spawn(async move {
        // The whole stream, its sender too: a dropped sender ends the controller's stream.
        let mut c = c;
        while let Ok(Some(reply)) = c.rx.message().await {
            if let Some(posebridge::api::grpc::pb::teleop_reply::Msg::Command(_)) = reply.msg {
                counter.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
        }
    });
    n
}

/// The operator's keypoints drive the robot: a result for the operator, a command for
/// the controller.
async fn drive(w: &mut Ws, n: &std::sync::atomic::AtomicUsize, when: &str) {
    let m =
        json!({"type": "keypoints", "capture_us": 77, "keypoints": crate::operator::arm_json(0.1)});
    w.send(Message::text(m.to_string())).await.unwrap();
    assert_eq!(next_of(w, "result").await["capture_us"], 77, "{when}");
    still_commanded(n, when).await;
}

/// More commands arrive within 5 s: the controller's session runs on.
async fn still_commanded(n: &std::sync::atomic::AtomicUsize, when: &str) {
    let before = n.load(std::sync::atomic::Ordering::Relaxed);
    let deadline = tokio::time::Instant::now() + Duration::from_secs(5);
    while n.load(std::sync::atomic::Ordering::Relaxed) <= before {
        assert!(
            tokio::time::Instant::now() < deadline,
            "{when}: the controller gets commands ({before} so far)"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}
