//! Robot commands over a real socket: `GET /v1/robots`, `robot` in `/v1/keypoints`,
//! governed motion from a previous command, holds, and an unknown robot.

mod common;

use reqwest::{Client, StatusCode};
use serde_json::{json, Value};

fn body(elbow_visibility: f64, extra: Value) -> Value {
    let mut b = json!({"keypoints": [
        {"name": "left_shoulder", "x": 0.2, "y": -0.5, "z": 0.0},
        {"name": "right_shoulder", "x": -0.2, "y": -0.5, "z": 0.0},
        {"name": "left_hip", "x": 0.1, "y": 0.0, "z": 0.0},
        {"name": "right_hip", "x": -0.1, "y": 0.0, "z": 0.0},
        // The right arm reaching forward, elbow bent.
        {"name": "right_elbow", "x": -0.22, "y": -0.3, "z": -0.2, "visibility": elbow_visibility},
        {"name": "right_wrist", "x": -0.25, "y": -0.35, "z": -0.45},
    ], "robot": "ur5e"});
    for (k, v) in extra.as_object().unwrap() {
        b[k] = v.clone();
    }
    b
}

/// The robot's home pose, as the server lists it.
async fn home(client: &Client, server: &common::Server) -> Vec<f64> {
    let robots: Value = common::get_json(client, server, "/v1/robots").await;
    robots["robots"][0]["joints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| j["home"].as_f64().unwrap())
        .collect()
}

async fn post(client: &Client, server: &common::Server, b: &Value) -> reqwest::Response {
    client
        .post(server.url("/v1/keypoints"))
        .header("content-type", "application/json")
        .body(b.to_string())
        .send()
        .await
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robots_are_listed_with_limits() {
    let server = common::serve(common::test_config(), true).await;
    let robots: Value = common::get_json(&Client::new(), &server, "/v1/robots").await;
    let ur = &robots["robots"][0];
    assert_eq!(ur["name"], "ur5e");
    assert_eq!(ur["joints"].as_array().unwrap().len(), 6);
    assert_eq!(ur["joints"][2]["name"], "elbow_joint");
    assert!(ur["joints"][0]["acceleration"].as_f64().unwrap() > 0.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_move_within_limits_from_the_previous_one() {
    let server = common::serve(common::test_config(), true).await;
    let client = Client::new();
    // No previous command: the robot is at home and nothing moves yet.
    let first: Value = post(&client, &server, &body(0.95, json!({})))
        .await
        .json()
        .await
        .unwrap();
    let cmd = &first["command"];
    assert_eq!(cmd["robot"], "ur5e");
    let home = home(&client, &server).await;
    for (q, h) in cmd["positions"].as_array().unwrap().iter().zip(&home) {
        assert!((q.as_f64().unwrap() - h).abs() < 1e-9);
    }
    // From home, 33 ms later: every joint moves, within 4 rad/s² · 0.033 s of rest.
    let previous = json!({"previous": {"positions": home, "timestamp": 10.0}, "timestamp": 10.033});
    let r: Value = post(&client, &server, &body(0.95, previous))
        .await
        .json()
        .await
        .unwrap();
    let cmd = &r["command"];
    let moved: Vec<f64> = cmd["velocities"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(moved.iter().take(3).any(|v| v.abs() > 0.0), "{cmd}");
    assert!(
        moved.iter().all(|v| v.abs() <= 8.0 * 0.033 + 1e-9),
        "acceleration-limited from rest: {moved:?}"
    );
    assert!(
        cmd["status"]
            .as_array()
            .unwrap()
            .iter()
            .any(|s| s == "acceleration_limit"),
        "{cmd}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_arm_with_no_usable_elbow_holds_and_an_unknown_robot_is_404() {
    let server = common::serve(common::test_config(), true).await;
    let client = Client::new();
    // Elbow and wrist both occluded: nothing to fill from, the arm's joints hold.
    let home = home(&client, &server).await;
    let mut b = body(
        0.1,
        json!({"previous": {"positions": home, "timestamp": 1.0}, "timestamp": 1.033}),
    );
    b["keypoints"][5]["visibility"] = json!(0.1);
    let r: Value = post(&client, &server, &b).await.json().await.unwrap();
    let cmd = &r["command"];
    assert!(
        cmd["status"]
            .as_array()
            .unwrap()
            .iter()
            .any(|s| s == "held"),
        "{cmd}"
    );
    assert!(
        cmd["velocities"]
            .as_array()
            .unwrap()
            .iter()
            .all(|v| v.as_f64().unwrap() == 0.0),
        "held at rest: {cmd}"
    );

    let r = post(&client, &server, &body(0.95, json!({"robot": "ur6"}))).await;
    assert_eq!(r.status(), StatusCode::NOT_FOUND);
    let err: Value = r.json().await.unwrap();
    assert_eq!(
        (err["kind"].as_str(), err["field"].as_str()),
        (Some("unknown_robot"), Some("robot"))
    );
    let bad = post(
        &client,
        &server,
        &body(
            0.95,
            json!({"previous": {"positions": [0.0], "timestamp": "x"}}),
        ),
    )
    .await;
    assert_eq!(bad.status(), StatusCode::UNPROCESSABLE_ENTITY);
}
