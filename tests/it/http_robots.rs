//! Robot commands over a real socket: `GET /v1/robots`, `robot` in `/v1/keypoints`,
//! governed motion from a previous command, holds, and an unknown robot.

use crate::common;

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

/// The UR5e's entry in `GET /v1/robots`.
fn ur5e(robots: &Value) -> &Value {
    robots["robots"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["name"] == "ur5e")
        .unwrap()
}

/// The robot's home pose, as the server lists it.
async fn home(client: &Client, server: &common::Server) -> Vec<f64> {
    let robots: Value = common::get_json(client, server, "/v1/robots").await;
    ur5e(&robots)["joints"]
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
    let ur = ur5e(&robots);
    let so = robots["robots"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["name"] == "so101")
        .expect("the 5-DOF arm with a gripper is shipped");
    assert_eq!(so["joints"][5]["name"], "gripper");
    assert_eq!(so["modes"], json!(["joint", "cartesian"]));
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
            // From rest the jerk limit binds first (it ramps the acceleration up).
            .any(|s| s == "acceleration_limit" || s == "jerk_limit"),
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

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cartesian_mode_converges_to_the_scaled_wrist_within_limits() {
    let server = common::serve(common::test_config(), true).await;
    let client = Client::new();
    let robot = posebridge::robot::registry::Robot::load(
        std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/robots")),
        "ur5e",
    )
    .unwrap();
    // The right wrist relative to its shoulder, in the torso frame (identity here), mapped
    // as robots/ur5e.toml says: origin + scale · rotation · (wrist − shoulder).
    let c = robot.config.cartesian.clone().unwrap();
    let rel = nalgebra::Vector3::new(-0.25 + 0.2, -0.35 + 0.5, -0.45);
    let rotation = nalgebra::Matrix3::from_fn(|i, j| c.rotation[i][j]);
    let target = nalgebra::Vector3::from(c.origin) + rotation * rel * c.scale;
    let mut previous = json!({"positions": home(&client, &server).await, "timestamp": 0.0});
    let mut t = 0.0;
    for _ in 0..300 {
        t += 0.033;
        let r: Value = post(
            &client,
            &server,
            &body(
                0.95,
                json!({"mode": "cartesian", "previous": previous, "timestamp": t}),
            ),
        )
        .await
        .json()
        .await
        .unwrap();
        let cmd = &r["command"];
        for (v, j) in cmd["velocities"]
            .as_array()
            .unwrap()
            .iter()
            .zip(&robot.model.joints)
        {
            assert!(v.as_f64().unwrap().abs() <= j.velocity + 1e-9, "{cmd}");
        }
        previous =
            json!({"positions": cmd["positions"], "velocities": cmd["velocities"], "timestamp": t});
    }
    let q: Vec<f64> = previous["positions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let tip = posebridge::robot::kinematics::forward(&robot.model, &q)
        .unwrap()
        .translation
        .vector;
    assert!(
        (tip - target).norm() < 0.005,
        "tip {tip:?}, target {target:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_arm_with_implausible_bones_holds_the_robot() {
    let server = common::serve(common::test_config(), true).await;
    let client = Client::new();
    let home = home(&client, &server).await;
    // Given bones of 0.30 / 0.26 m, but the detected wrist is 0.7 m from the elbow: a
    // swapped joint or another person's hand, not this arm.
    let mut b = body(
        0.95,
        json!({"previous": {"positions": home, "timestamp": 1.0}, "timestamp": 1.033,
        "bones": {"right": {"upper_arm": 0.30, "forearm": 0.26}}}),
    );
    b["keypoints"][5] = json!({"name": "right_wrist", "x": -0.25, "y": -0.3, "z": -0.9});
    let r: Value = post(&client, &server, &b).await.json().await.unwrap();
    let cmd = &r["command"];
    let status: Vec<&str> = cmd["status"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap())
        .collect();
    assert!(
        status.contains(&"implausible") && status.contains(&"held"),
        "{cmd}"
    );
    // The hold is the service's decision: no joint claims a non-finite target.
    assert!(!status.contains(&"non_finite"), "{cmd}");
    assert!(
        cmd["limited_by"]
            .as_array()
            .unwrap()
            .iter()
            .all(|v| v.as_array().unwrap().is_empty()),
        "{cmd}"
    );
    assert!(
        cmd["velocities"]
            .as_array()
            .unwrap()
            .iter()
            .all(|v| v.as_f64().unwrap() == 0.0),
        "{cmd}"
    );
    // The same frame with a plausible wrist moves.
    b["keypoints"][5] = json!({"name": "right_wrist", "x": -0.25, "y": -0.35, "z": -0.45});
    let r: Value = post(&client, &server, &b).await.json().await.unwrap();
    assert!(
        !r["command"]["status"]
            .as_array()
            .unwrap()
            .iter()
            .any(|s| s == "implausible"),
        "{}",
        r["command"]
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_keypoint_that_moved_faster_than_a_person_holds_the_robot() {
    let server = common::serve(common::test_config(), true).await;
    let client = Client::new();
    let home = home(&client, &server).await;
    // 33 ms ago the right wrist was 0.5 m lower: 15 m/s, beyond any operator.
    let previous = |wrist_y: f64| {
        json!({"previous": {"positions": home, "timestamp": 1.0, "keypoints": [
            {"name": "right_wrist", "x": -0.25, "y": wrist_y, "z": -0.45}]}, "timestamp": 1.033})
    };
    let r: Value = post(&client, &server, &body(0.95, previous(0.15)))
        .await
        .json()
        .await
        .unwrap();
    let status = r["command"]["status"].as_array().unwrap().clone();
    assert!(
        status.contains(&json!("implausible_speed")) && status.contains(&json!("held")),
        "{status:?}"
    );
    // 3 cm: a plausible move, the robot follows.
    let r: Value = post(&client, &server, &body(0.95, previous(-0.32)))
        .await
        .json()
        .await
        .unwrap();
    assert!(
        !r["command"]["status"]
            .as_array()
            .unwrap()
            .contains(&json!("implausible_speed")),
        "{}",
        r["command"]
    );
    // Garbage in the previous keypoints is refused, naming the field.
    let mut b = body(0.95, previous(0.15));
    b["previous"]["keypoints"][0]["z"] = json!(1e6);
    let r = post(&client, &server, &b).await;
    assert_eq!(r.status(), StatusCode::UNPROCESSABLE_ENTITY);
    let err: Value = r.json().await.unwrap();
    assert_eq!(err["field"], "previous.keypoints[0].z");
    let text = common::metrics_text(&client, &server).await;
    assert!(
        text.contains(r#"posebridge_safety_interventions_total{kind="implausible_speed"} 1"#),
        "counted once"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_carry_a_command_for_the_named_robot() {
    let server = common::serve(common::test_config(), true).await;
    let client = Client::new();
    let image = common::fixture("astronaut.jpg");
    let post_frame = |query: &'static str| {
        client
            .post(server.url(&format!("/v1/frames{query}")))
            .header("content-type", "image/jpeg")
            .body(image.clone())
            .send()
    };
    let r: Value = post_frame("?robot=so101&mode=cartesian")
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let cmd = &r["command"];
    assert_eq!(cmd["robot"], "so101");
    assert_eq!(cmd["joint_names"].as_array().unwrap().len(), 6);
    assert!(!r["people"].as_array().unwrap().is_empty());
    // Without a robot there is no command.
    let r: Value = post_frame("").await.unwrap().json().await.unwrap();
    assert!(r.get("command").is_none());
    for (query, status, field) in [
        ("?robot=so102", StatusCode::NOT_FOUND, "robot"),
        (
            "?robot=so101&mode=sideways",
            StatusCode::UNPROCESSABLE_ENTITY,
            "mode",
        ),
        (
            "?robot=so101&timestamp=soon",
            StatusCode::UNPROCESSABLE_ENTITY,
            "timestamp",
        ),
        ("?robt=so101", StatusCode::UNPROCESSABLE_ENTITY, "robt"),
    ] {
        let r = post_frame(query).await.unwrap();
        assert_eq!(r.status(), status, "{query}");
        let err: Value = r.json().await.unwrap();
        assert_eq!(err["field"], field, "{query}: {err}");
    }
    // Multipart with the previous command: governed from there, 33 ms on.
    let home: Vec<f64> = vec![0.0; 6];
    let form = reqwest::multipart::Form::new()
        .part(
            "image",
            reqwest::multipart::Part::bytes(image.clone())
                .mime_str("image/jpeg")
                .unwrap(),
        )
        .text(
            "previous",
            json!({"positions": home, "timestamp": 5.0}).to_string(),
        );
    let r: Value = client
        .post(server.url("/v1/frames?robot=so101&timestamp=5.033"))
        .multipart(form)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let v = r["command"]["velocities"].as_array().unwrap();
    assert!(
        v.iter().any(|v| v.as_f64().unwrap() != 0.0),
        "moved from the previous command: {}",
        r["command"]
    );
    assert!(v
        .iter()
        .all(|v| v.as_f64().unwrap().abs() <= 20.0 * 0.033 + 1e-9));
}
