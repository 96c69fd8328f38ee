//! Operator stations attached to a controller's session, over real sockets: a gRPC
//! controller stream plus an operator posting frames and keypoints (REST) or streaming
//! over the WebSocket; the controller's commands follow the operator, its own inputs are
//! refused, it sees attach/detach; operator silence holds the robot; controller loss is
//! told at once; one operator at a time; the operator's e-stop and resume; keys and scopes.

use crate::common;
use crate::teleop_support::*;

use std::time::Duration;

use futures::{SinkExt, StreamExt};
use pb::session_event::Kind;
use posebridge::api::grpc::pb;
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::Message;

pub(crate) type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// The right arm reaching forward with the wrist at `wrist_x`, as REST/WebSocket JSON.
pub(crate) fn arm_json(wrist_x: f32) -> Value {
    let kps: Vec<Value> = right_arm(wrist_x)
        .into_iter()
        .map(|k| json!({"name": k.name, "x": k.x, "y": k.y, "z": k.z}))
        .collect();
    Value::Array(kps)
}

pub(crate) async fn post_keypoints(
    server: &common::FullServer,
    robot_id: &str,
    wrist_x: f32,
    capture_us: u64,
    token: Option<&str>,
) -> reqwest::Response {
    let mut r = reqwest::Client::new()
        .post(format!(
            "http://{}/v1/robots/{robot_id}/keypoints",
            server.http
        ))
        .json(&json!({"keypoints": arm_json(wrist_x), "capture_us": capture_us}));
    if let Some(t) = token {
        r = r.bearer_auth(t);
    }
    r.send().await.unwrap()
}

pub(crate) async fn ws(server: &common::FullServer, robot_id: &str, hello: Value) -> Ws {
    let url = format!("ws://{}/v1/robots/{robot_id}/operate", server.http);
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
    ws.send(Message::text(hello.to_string())).await.unwrap();
    ws
}

/// The next JSON message of `type` (others skipped), within 10 s.
pub(crate) async fn next_of(ws: &mut Ws, ty: &str) -> Value {
    tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            match ws.next().await {
                Some(Ok(Message::Text(t))) => {
                    let v: Value = serde_json::from_str(t.as_str()).unwrap();
                    if v["type"] == ty {
                        return v;
                    }
                }
                Some(Ok(_)) => {}
                other => panic!("the socket ended waiting for {ty}: {other:?}"),
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("a {ty} message within 10 s"))
}

/// The next event of `kind`.
pub(crate) async fn event_of(ws: &mut Ws, kind: &str) -> Value {
    loop {
        let e = next_of(ws, "event").await;
        if e["kind"] == kind {
            return e;
        }
    }
}

pub(crate) fn hello() -> Value {
    json!({"type": "hello", "api_key": null, "take_over": false, "hands": true})
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rest_inputs_drive_the_controllers_session_and_its_own_are_refused() {
    let server = common::serve_all(common::test_config(), true).await;
    let mut c = started_patient(&server, "so101").await;
    let a = post_keypoints(&server, "so101", -0.25, 1_000, None).await;
    assert_eq!(a.status(), 200);
    let a: Value = a.json().await.unwrap();
    assert_eq!(a["capture_us"], 1_000);
    assert_eq!(a["controller"]["connected"], true);
    assert_eq!(
        a["joints"].as_array().unwrap().len(),
        6,
        "the keypoints given, filled"
    );
    let attached = c.event(Kind::OperatorAttached).await;
    assert!(attached.detail.contains("rest"), "{}", attached.detail);
    let (first, _) = c.command().await;
    assert_eq!(
        first.capture_time_us, 1_000,
        "the controller gets the command"
    );
    // A different pose: a different command, on both sides.
    let mut last = first.positions.clone();
    for (i, x) in [-0.05f32, 0.1, 0.2].into_iter().enumerate() {
        let capture = 2_000 + i as u64;
        let b: Value = post_keypoints(&server, "so101", x, capture, None)
            .await
            .json()
            .await
            .unwrap();
        assert_eq!(b["capture_us"], capture);
        let (cmd, _) = c.command().await;
        assert_eq!(cmd.capture_time_us, capture);
        last = cmd.positions;
    }
    assert_ne!(first.positions, last, "the commands follow the operator");
    // A frame: people with image keypoints and the command built from it.
    let jpeg = common::fixture("astronaut.jpg");
    let r = reqwest::Client::new()
        .post(format!(
            "http://{}/v1/robots/so101/frames?capture_us=9000",
            server.http
        ))
        .header("content-type", "image/jpeg")
        .body(jpeg)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let f: Value = r.json().await.unwrap();
    assert_eq!(f["people"].as_array().unwrap().len(), 1, "{f}");
    assert_eq!(f["people"][0]["keypoints"].as_array().unwrap().len(), 33);
    assert!(f["width"].as_u64().unwrap() > 0);
    assert_eq!(f["command"]["positions"].as_array().unwrap().len(), 6);
    // The controller's own input is refused while the operator is attached.
    c.send(keypoints(0.0, 77)).await;
    let why = c.rejection().await;
    assert!(
        why.contains("operator") && why.contains("attached"),
        "{why}"
    );
    // Bad input: 422 naming the field, and nothing driven.
    let bad = reqwest::Client::new()
        .post(format!("http://{}/v1/robots/so101/keypoints", server.http))
        .json(&json!({"keypoints": [{"name": "left_shoulder", "x": 1e9, "y": 0, "z": 0}]}))
        .send()
        .await
        .unwrap();
    assert_eq!(bad.status(), 422);
    let body: Value = bad.json().await.unwrap();
    assert!(
        body["field"].as_str().unwrap().starts_with("keypoints"),
        "{body}"
    );
    let bad_id = post_keypoints(&server, "arm%201", 0.0, 1, None).await;
    assert_eq!(bad_id.status(), 422);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_a_controller_409_and_one_operator_at_a_time() {
    let server = common::serve_all(common::test_config(), true).await;
    let r = post_keypoints(&server, "so101", 0.0, 1, None).await;
    assert_eq!(r.status(), 409);
    let body: Value = r.json().await.unwrap();
    assert_eq!(body["kind"], "no_controller", "{body}");
    // The refused REST operator holds nothing: a WebSocket operator attaches at once,
    // and once the controller is up a REST operator is refused while it is attached.
    let mut second = ws(&server, "so101", hello()).await;
    assert_eq!(next_of(&mut second, "attached").await["robot_id"], "so101");
    let _c = started_patient(&server, "so101").await;
    let r = post_keypoints(&server, "so101", 0.0, 1, None).await;
    assert_eq!(r.status(), 409);
    let body: Value = r.json().await.unwrap();
    assert_eq!(body["kind"], "already_attached", "{body}");
    drop(second);
    // Another robot: a WebSocket operator attaches, and a REST one is refused.
    let mut first = ws(&server, "ur5e-1", hello()).await;
    let a = next_of(&mut first, "attached").await;
    assert_eq!(a["robot_id"], "ur5e-1");
    let state = next_of(&mut first, "controller").await;
    assert_eq!(state["connected"], false);
    let r = post_keypoints(&server, "ur5e-1", 0.0, 1, None).await;
    assert_eq!(r.status(), 409);
    let body: Value = r.json().await.unwrap();
    assert_eq!(body["kind"], "no_controller", "{body}");
    // Frames with no controller are answered and drive nothing.
    first
        .send(Message::text(
            json!({"type": "keypoints", "capture_us": 5, "keypoints": arm_json(0.0)}).to_string(),
        ))
        .await
        .unwrap();
    let e = event_of(&mut first, "input_rejected").await;
    assert!(
        e["detail"].as_str().unwrap().contains("no controller"),
        "{e}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_websocket_operator_drives_stops_and_resumes_the_robot() {
    let server = common::serve_all(common::test_config(), true).await;
    let mut c = started_patient(&server, "so101").await;
    let mut op = ws(&server, "so101", hello()).await;
    let a = next_of(&mut op, "attached").await;
    assert_eq!(a["robot"], "so101");
    assert_eq!(a["joint_names"].as_array().unwrap().len(), 6);
    c.event(Kind::OperatorAttached).await;
    // Binary frames: 8 bytes of capture time, then the JPEG.
    let jpeg = common::fixture("astronaut.jpg");
    let mut frame = 4_242u64.to_le_bytes().to_vec();
    frame.extend_from_slice(&jpeg);
    op.send(Message::binary(frame)).await.unwrap();
    let r = next_of(&mut op, "result").await;
    assert_eq!(r["capture_us"], 4_242);
    assert_eq!(r["people"].as_array().unwrap().len(), 1, "{r}");
    let (cmd, _) = c.command().await;
    assert_eq!(cmd.capture_time_us, 4_242);
    let mut positions = Vec::new();
    for (i, x) in [-0.25f32, 0.2].into_iter().enumerate() {
        let m = json!({"type": "keypoints", "capture_us": 10 + i, "keypoints": arm_json(x)});
        op.send(Message::text(m.to_string())).await.unwrap();
        let r = next_of(&mut op, "result").await;
        assert_eq!(r["capture_us"], 10 + i as u64);
        let (cmd, _) = c.command().await;
        positions.push(cmd.positions);
    }
    assert_ne!(
        positions[0], positions[1],
        "the commands follow the operator"
    );
    // The operator's e-stop latches the controller's stream at once.
    let m = json!({"type": "estop", "reason": "operator button"});
    op.send(Message::text(m.to_string())).await.unwrap();
    let e = c.event(Kind::Estop).await;
    assert_eq!(e.detail, "operator button");
    let (held, _) = c.any_command().await;
    assert!(has(&held, "estop"), "{:?}", held.status);
    let e = event_of(&mut op, "estop").await;
    assert_eq!(e["detail"], "operator button");
    // Resume needs a fresh measured state, as the controller's does: the controller sends it.
    c.send(pb::TeleopRequest {
        msg: Some(pb::teleop_request::Msg::State(at_home("so101"))),
    })
    .await;
    tokio::time::sleep(Duration::from_millis(50)).await;
    op.send(Message::text(json!({"type": "resume"}).to_string()))
        .await
        .unwrap();
    c.event(Kind::Resumed).await;
    event_of(&mut op, "resumed").await;
    // Ping/pong, and closing the socket detaches.
    let m = json!({"type": "ping", "client_time_us": 12});
    op.send(Message::text(m.to_string())).await.unwrap();
    assert_eq!(next_of(&mut op, "pong").await["client_time_us"], 12);
    op.close(None).await.unwrap();
    let d = c.event(Kind::OperatorDetached).await;
    assert!(d.detail.contains("detached"), "{}", d.detail);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn operator_silence_holds_and_the_controllers_loss_is_told_at_once() {
    let server = common::serve_all(common::test_config(), true).await;
    // The default 100 ms hold timeout.
    let mut c = started(&server, "so101").await;
    let mut op = ws(&server, "so101", hello()).await;
    next_of(&mut op, "attached").await;
    let m = json!({"type": "keypoints", "capture_us": 1, "keypoints": arm_json(0.0)});
    op.send(Message::text(m.to_string())).await.unwrap();
    next_of(&mut op, "result").await;
    let (cmd, _) = c.command().await;
    assert_eq!(cmd.capture_time_us, 1);
    // Then nothing: the watchdog holds, on both sides.
    c.event(Kind::Watchdog).await;
    let (held, _) = c.until("watchdog").await;
    assert!(has(&held, "watchdog"));
    event_of(&mut op, "watchdog").await;
    loop {
        let s = next_of(&mut op, "controller").await;
        if s["holding"] == true {
            assert_eq!(s["connected"], true);
            break;
        }
    }
    // The controller goes away: the operator is told at once and stays attached.
    let started = std::time::Instant::now();
    drop(c);
    event_of(&mut op, "controller_left").await;
    assert!(started.elapsed() < Duration::from_secs(2));
    let s = next_of(&mut op, "controller").await;
    assert_eq!(s["connected"], false);
    // The next controller finds it attached.
    let mut c2 = started_patient(&server, "so101").await;
    c2.event(Kind::OperatorAttached).await;
    op.send(Message::text(m.to_string())).await.unwrap();
    let (cmd, _) = c2.command().await;
    assert_eq!(cmd.capture_time_us, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn operator_routes_need_the_robots_teleop_scope() {
    use crate::auth::{keys_file, TempDir};
    use posebridge::auth::Scope;
    let dir = TempDir::new("operator");
    let path = dir.0.join("keys.toml");
    let tokens = keys_file(
        &path,
        &[
            ("viewer", &[Scope::Infer], |_| {}),
            ("so101-op", &[Scope::Teleop(Some("so101".into()))], |_| {}),
        ],
    );
    let mut config = common::test_config();
    config.auth.keys_file = Some(path);
    config.teleop.allow_home_start = true;
    let server = common::serve_all(config, true).await;
    let r = post_keypoints(&server, "so101", 0.0, 1, None).await;
    assert_eq!(r.status(), 401);
    let r = post_keypoints(&server, "so101", 0.0, 1, Some(&tokens["viewer"])).await;
    assert_eq!(r.status(), 403);
    let r = post_keypoints(&server, "ur5e", 0.0, 1, Some(&tokens["so101-op"])).await;
    assert_eq!(r.status(), 403, "another robot's key");
    let r = post_keypoints(&server, "so101", 0.0, 1, Some(&tokens["so101-op"])).await;
    assert_eq!(r.status(), 409, "authorized; no controller yet");
    // WebSocket: the key in the hello (browsers cannot set headers).
    let mut w = ws(&server, "so101", hello()).await;
    assert_eq!(next_of(&mut w, "error").await["code"], "unauthenticated");
    let h = json!({"type": "hello", "api_key": tokens["viewer"]});
    let mut w = ws(&server, "so101", h).await;
    assert_eq!(next_of(&mut w, "error").await["code"], "forbidden");
    let h = json!({"type": "hello", "api_key": tokens["so101-op"]});
    let mut w = ws(&server, "ur5e", h).await;
    assert_eq!(
        next_of(&mut w, "error").await["code"],
        "forbidden",
        "another robot's key"
    );
    // The refused REST request took no lease: this key's WebSocket attaches at once.
    let h = json!({"type": "hello", "api_key": tokens["so101-op"]});
    let mut w = ws(&server, "so101", h).await;
    assert_eq!(next_of(&mut w, "attached").await["robot_id"], "so101");
}
