//! `POST /v1/keypoints` over a real socket: fills, every validation rule, and joints in
//! `/v1/frames`.

use crate::common;

use reqwest::{Client, StatusCode};
use serde_json::{json, Value};

fn torso() -> Vec<Value> {
    vec![
        json!({"name": "left_shoulder", "x": 0.2, "y": -0.5, "z": 0.0, "visibility": 0.99}),
        json!({"name": "right_shoulder", "x": -0.2, "y": -0.5, "z": 0.0, "visibility": 0.99}),
        json!({"name": "left_hip", "x": 0.1, "y": 0.0, "z": 0.0, "visibility": 0.99}),
        json!({"name": "right_hip", "x": -0.1, "y": 0.0, "z": 0.0, "visibility": 0.99}),
    ]
}

fn with_arm(elbow_visibility: f64) -> Value {
    let mut k = torso();
    k.push(json!({"name": "left_elbow", "x": 0.22, "y": -0.25, "z": -0.05, "visibility": elbow_visibility}));
    k.push(json!({"name": "left_wrist", "x": 0.3, "y": -0.02, "z": -0.15, "visibility": 0.97}));
    json!({"keypoints": k, "bones": {"left": {"upper_arm": 0.30, "forearm": 0.26}}})
}

async fn post(client: &Client, server: &common::Server, body: String) -> reqwest::Response {
    client
        .post(server.url("/v1/keypoints"))
        .header("content-type", "application/json")
        .body(body)
        .send()
        .await
        .unwrap()
}

/// The joint of that name in a keypoints response.
pub(crate) fn joint<'a>(body: &'a Value, name: &str) -> &'a Value {
    body["joints"]
        .as_array()
        .unwrap()
        .iter()
        .find(|j| j["name"] == name)
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_occluded_elbow_is_filled_with_the_given_bones() {
    let mut config = common::test_config();
    config.ik.method = posebridge::ik::fill::FillMethod::MlpOnCircle;
    let server = common::serve(config, true).await;
    let client = Client::new();
    let r = post(&client, &server, with_arm(0.1).to_string()).await;
    assert_eq!(r.status(), StatusCode::OK);
    let body: Value = r.json().await.unwrap();
    let elbow = joint(&body, "left_elbow");
    assert_eq!(elbow["source"], "ik_mlp", "{body}");
    assert!(elbow["confidence"].as_f64().unwrap() > 0.0);
    let d = ["x", "y", "z"]
        .iter()
        .map(|k| {
            (elbow[k].as_f64().unwrap() - joint(&body, "left_shoulder")[k].as_f64().unwrap())
                .powi(2)
        })
        .sum::<f64>()
        .sqrt();
    assert!((d - 0.30).abs() < 1e-3, "upper arm {d} m, given 0.30");
    assert_eq!(joint(&body, "left_wrist")["source"], "detected");

    // A visible elbow is passed through untouched.
    let body: Value = post(&client, &server, with_arm(0.9).to_string())
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(joint(&body, "left_elbow")["source"], "detected");
    assert_eq!(joint(&body, "left_elbow")["x"], 0.22);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_default_fill_is_the_network_and_stays_near_the_arm() {
    let server = common::serve(common::test_config(), true).await;
    let client = Client::new();
    let body: Value = post(&client, &server, with_arm(0.1).to_string())
        .await
        .json()
        .await
        .unwrap();
    let elbow = joint(&body, "left_elbow");
    assert_eq!(elbow["source"], "ik_mlp");
    let shoulder = joint(&body, "left_shoulder");
    let d = ["x", "y", "z"]
        .iter()
        .map(|k| (elbow[k].as_f64().unwrap() - shoulder[k].as_f64().unwrap()).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!((0.15..0.45).contains(&d), "a plausible upper arm: {d} m");
    // Each filled joint says how far off it expects to be; detected ones say nothing.
    let expected = elbow["expected_error_m"].as_f64().unwrap();
    assert!((0.0..0.5).contains(&expected), "{expected}");
    assert!(shoulder.get("expected_error_m").is_none());

    // The request's bones are inputs: other bones, another elbow.
    let mut longer = with_arm(0.1);
    longer["bones"]["left"] = json!({"upper_arm": 0.36, "forearm": 0.30});
    let body: Value = post(&client, &server, longer.to_string())
        .await
        .json()
        .await
        .unwrap();
    let other = joint(&body, "left_elbow");
    let moved = ["x", "y", "z"]
        .iter()
        .map(|k| (other[k].as_f64().unwrap() - elbow[k].as_f64().unwrap()).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(moved > 1e-3, "the bones changed nothing ({moved} m)");

    // Shoulders 1 cm apart (a side view, a glitch): the network's inputs, divided by the
    // shoulder width, would be noise, so the elbow is filled geometrically instead.
    let mut narrow = with_arm(0.1);
    narrow["keypoints"][1]["x"] = json!(0.19);
    let r = post(&client, &server, narrow.to_string()).await;
    assert_eq!(r.status(), StatusCode::OK);
    let body: Value = r.json().await.unwrap();
    let elbow = joint(&body, "left_elbow");
    assert_eq!(elbow["source"], "ik_geometric", "{body}");
    assert!(["x", "y", "z"]
        .iter()
        .all(|k| elbow[k].as_f64().unwrap().is_finite()));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_bad_request_names_its_field_and_changes_nothing() {
    let server = common::serve(common::test_config(), true).await;
    let client = Client::new();
    let mut unknown = torso();
    unknown.push(json!({"name": "left_elboww", "x": 0.0, "y": 0.0, "z": 0.0}));
    let mut huge = torso();
    huge.push(json!({"name": "left_elbow", "x": 0.0, "y": 50.0, "z": 0.0}));
    let mut vis = torso();
    vis.push(json!({"name": "left_elbow", "x": 0.0, "y": 0.0, "z": 0.0, "visibility": 1.5}));
    let mut dup = torso();
    dup.push(json!({"name": "left_hip", "x": 0.0, "y": 0.0, "z": 0.0}));
    let cases: Vec<(String, StatusCode, &str, &str)> = vec![
        (
            json!({"keypoints": unknown}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_input",
            "keypoints[4].name",
        ),
        (
            json!({"keypoints": huge}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_input",
            "keypoints[4].y",
        ),
        (
            json!({"keypoints": vis}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_input",
            "keypoints[4].visibility",
        ),
        (
            json!({"keypoints": dup}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_input",
            "keypoints[4].name",
        ),
        (
            json!({"keypoints": &torso()[..3]}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_input",
            "keypoints",
        ),
        (
            json!({"keypoints": []}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_input",
            "keypoints",
        ),
        // Not finite: 1e39 overflows f32 to infinity.
        (
            with_arm(0.1).to_string().replace("0.22", "1e39"),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_input",
            "keypoints[4].x",
        ),
        // Wrong shapes.
        (
            json!({"keypoints": {"name": "left_hip"}}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_input",
            "keypoints",
        ),
        (
            json!({"keypoints": [{"name": "left_hip", "x": "0", "y": 0, "z": 0}]}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_input",
            "keypoints[0].x",
        ),
        (
            json!({"keypoints": [[0.1, 0.2, 0.3]]}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_input",
            "keypoints[0][0]",
        ),
        (
            json!({"points": []}).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_input",
            "points",
        ),
        (
            json!({"keypoints": torso(), "bones": {"left": {"upper_arm": 3.0, "forearm": 0.26}}})
                .to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_input",
            "bones.left",
        ),
        (
            "{\"keypoints\": [".to_string(),
            StatusCode::BAD_REQUEST,
            "malformed_json",
            "body",
        ),
    ];
    for (body, status, kind, field) in cases {
        let r = post(&client, &server, body.clone()).await;
        assert_eq!(r.status(), status, "{body}");
        let err: Value = r.json().await.unwrap();
        assert_eq!(
            (
                err["kind"].as_str().unwrap(),
                err["field"].as_str().unwrap()
            ),
            (kind, field),
            "{body}: {err}"
        );
        let ok = post(&client, &server, with_arm(0.1).to_string()).await;
        assert_eq!(ok.status(), StatusCode::OK, "still serving after {body}");
    }
    let r = client
        .post(server.url("/v1/keypoints"))
        .header("content-type", "text/plain")
        .body("{}")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNSUPPORTED_MEDIA_TYPE);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_return_joints_per_person() {
    let server = common::serve(common::test_config(), true).await;
    let client = Client::new();
    let r = common::post_fixture(&client, &server, "astronaut.png").await;
    let body: Value = r.json().await.unwrap();
    let joints = body["people"][0]["joints"].as_array().unwrap();
    assert_eq!(joints.len(), 33);
    assert!(joints
        .iter()
        .all(|j| ["detected", "ik_geometric", "ik_mlp", "held"]
            .contains(&j["source"].as_str().unwrap())));
    assert!(body["timings_ms"]["ik"].as_f64().is_some());
}
