//! Issue 14's retargeting cases, measured on the stream the robot receives (the scenarios
//! of `posebridge bench-robot` and docs/retargeting.md): on main before the fix the wrap
//! swung UR5e wrist_1 by 3.03 rad, the T-pose noise moved shoulder_lift over 1.31 rad, a
//! straight elbow moved wrist_3 over 2.97 rad, and irregular gaps gave 53× the acceleration
//! limit. And a stateless request's unusable previous command is refused, naming the field.

use crate::common;

use posebridge::robot::bench::scenarios;
use posebridge::robot::registry::RobotRegistry;
use reqwest::{Client, StatusCode};
use serde_json::{json, Value};

fn registry() -> RobotRegistry {
    RobotRegistry::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/robots"
    )))
    .unwrap()
}

#[test]
fn every_scenario_keeps_every_limit_and_the_issue_cases_are_bounded() {
    let reg = registry();
    for name in ["ur5e", "so101"] {
        let robot = reg.get(name).unwrap();
        for s in scenarios(robot) {
            let r = s.ratios;
            // 1e-9 of rounding in third differences at 2 ms.
            for (what, ratio) in [
                ("position", r.position),
                ("velocity", r.velocity),
                ("acceleration", r.acceleration),
                ("jerk", r.jerk),
            ] {
                assert!(
                    ratio <= 1.0 + 1e-6,
                    "{name} {}: {what} ratio {ratio}",
                    s.name
                );
            }
            let bound = match s.name.as_str() {
                // The operator's own turn: 0.5 rad of internal rotation, at scale 0.5.
                "internal rotation crossing ±π" if name == "ur5e" => Some(0.3),
                "T-pose (abduction 89°), 1 cm noise" => Some(0.05),
                "straight elbow, 1 cm noise" => Some(0.3),
                "cartesian: wrist circling 5 cm around the shoulder axis" if name == "ur5e" => {
                    Some(0.1)
                }
                "cartesian: 8 cm circle in front, five laps" => Some(0.01),
                _ => None,
            };
            if let (Some(bound), Some(value)) = (bound, s.value) {
                assert!(value <= bound, "{name} {}: {} > {bound}", s.name, s.figure);
            }
        }
    }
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
async fn an_unusable_previous_command_is_refused_naming_the_field() {
    let server = common::serve(common::test_config(), true).await;
    let client = Client::new();
    let body = |previous: Value| {
        json!({"keypoints": [
            {"name": "left_shoulder", "x": 0.2, "y": -0.5, "z": 0.0},
            {"name": "right_shoulder", "x": -0.2, "y": -0.5, "z": 0.0},
            {"name": "left_hip", "x": 0.1, "y": 0.0, "z": 0.0},
            {"name": "right_hip", "x": -0.1, "y": 0.0, "z": 0.0},
            {"name": "right_elbow", "x": -0.22, "y": -0.3, "z": -0.2},
            {"name": "right_wrist", "x": -0.25, "y": -0.35, "z": -0.45},
        ], "robot": "ur5e", "previous": previous, "timestamp": 1.033})
    };
    let home = registry().get("ur5e").unwrap().config.home.clone();
    for (previous, field) in [
        (
            json!({"positions": [0.0, 0.0], "timestamp": 1.0}),
            "previous.positions",
        ),
        (
            // shoulder_lift beyond its ±2π.
            json!({"positions": [0.0, -7.0, 1.0, -1.0, -1.0, 0.0], "timestamp": 1.0}),
            "previous.positions[1]",
        ),
        (
            json!({"positions": home, "velocities": [0.0, 0.0, 0.0, 0.0, 0.0], "timestamp": 1.0}),
            "previous.velocities",
        ),
        (
            json!({"positions": home, "velocities": [0.0, 0.0, 9.0, 0.0, 0.0, 0.0], "timestamp": 1.0}),
            "previous.velocities[2]",
        ),
    ] {
        let r = post(&client, &server, &body(previous)).await;
        assert_eq!(r.status(), StatusCode::UNPROCESSABLE_ENTITY, "{field}");
        let err: Value = r.json().await.unwrap();
        assert_eq!(err["field"], field, "{err}");
    }
    // A valid one is accepted.
    let ok = post(
        &client,
        &server,
        &body(json!({"positions": home, "timestamp": 1.0})),
    )
    .await;
    assert_eq!(ok.status(), StatusCode::OK);
}
