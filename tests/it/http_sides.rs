//! Left/right swaps over a real socket (`POST /v1/keypoints`): a request whose arm labels
//! are exchanged comes back repaired and flagged, its command held and flagged; a normal
//! one, and MediaPipe's own keypoints of the fixtures' photos, are left alone.

use crate::common;
use crate::http_keypoints::joint;

use reqwest::{Client, StatusCode};
use serde_json::{json, Value};

/// Both arms hanging, elbows bent forward, the left elbow occluded; `swap` exchanges the
/// labels of the elbows and wrists, as a detector does when it confuses the arms.
fn body(swap: bool) -> Value {
    fn side(swap: bool, s: &'static str) -> &'static str {
        match (swap, s) {
            (true, "left") => "right",
            (true, _) => "left",
            (false, s) => s,
        }
    }
    let k = |name: String, x: f64, y: f64, z: f64, visibility: f64| json!({"name": name, "x": x, "y": y, "z": z, "visibility": visibility});
    json!({"keypoints": [
        k("left_shoulder".into(), 0.19, -0.5, 0.0, 0.99),
        k("right_shoulder".into(), -0.19, -0.5, 0.0, 0.99),
        k("left_hip".into(), 0.1, 0.0, 0.0, 0.99),
        k("right_hip".into(), -0.1, 0.0, 0.0, 0.99),
        k(format!("{}_elbow", side(swap, "left")), 0.25, -0.14, -0.08, 0.1),
        k(format!("{}_wrist", side(swap, "left")), 0.21, -0.09, -0.23, 0.97),
        k(format!("{}_elbow", side(swap, "right")), -0.21, -0.19, 0.0, 0.96),
        k(format!("{}_wrist", side(swap, "right")), -0.21, -0.09, -0.23, 0.97),
    ], "robot": "so101"})
}

async fn post(client: &Client, server: &common::Server, body: &Value) -> Value {
    let r = client
        .post(server.url("/v1/keypoints"))
        .header("content-type", "application/json")
        .body(body.to_string())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    r.json().await.unwrap()
}

fn swapped(body: &Value) -> Vec<String> {
    body["joints"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|j| j["side_swapped"] == true)
        .map(|j| j["name"].as_str().unwrap().to_string())
        .collect()
}

fn status(body: &Value) -> Vec<String> {
    serde_json::from_value(body["command"]["status"].clone()).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_swapped_request_comes_back_repaired_and_flagged_and_its_command_holds() {
    let server = common::serve(common::test_config(), true).await;
    let client = Client::new();

    let normal = post(&client, &server, &body(false)).await;
    assert!(swapped(&normal).is_empty(), "{normal}");
    assert!(
        !status(&normal).contains(&"side_swapped".to_string()),
        "{normal}"
    );
    assert_eq!(joint(&normal, "left_elbow")["source"], "ik_mlp");

    let arms = "posebridge_ik_sides_total{verdict=\"arms\"}";
    let before = common::metrics_text(&client, &server).await;
    assert_eq!(common::metric_value(&before, arms), Some(0.0));
    let repaired = post(&client, &server, &body(true)).await;
    let after = common::metrics_text(&client, &server).await;
    assert_eq!(common::metric_value(&after, arms), Some(1.0), "{after}");
    let mut moved = swapped(&repaired);
    moved.sort();
    assert_eq!(
        moved,
        ["left_elbow", "left_wrist", "right_elbow", "right_wrist"],
        "{repaired}"
    );
    // Each joint is back under its own name: the wrist sent as `right_wrist` at x = 0.21
    // is the left one, and the occluded elbow is filled from the left shoulder.
    assert_eq!(joint(&repaired, "left_wrist")["x"], 0.21);
    assert_eq!(joint(&repaired, "right_elbow")["source"], "detected");
    assert_eq!(joint(&repaired, "left_elbow")["source"], "ik_mlp");
    for k in ["x", "y", "z"] {
        let (a, b) = (
            &joint(&repaired, "left_elbow")[k],
            &joint(&normal, "left_elbow")[k],
        );
        assert!(
            (a.as_f64().unwrap() - b.as_f64().unwrap()).abs() < 1e-4,
            "{k}: {a} vs {b}"
        );
    }
    assert!(joint(&repaired, "left_shoulder")
        .get("side_swapped")
        .is_none());
    // so101 follows the right arm, whose labels were repaired: the command holds.
    assert!(
        status(&repaired).contains(&"side_swapped".to_string()),
        "{repaired}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mediapipes_keypoints_of_the_fixture_photos_are_not_swapped() {
    let server = common::serve(common::test_config(), true).await;
    let client = Client::new();
    let expected: Value = serde_json::from_slice(&common::fixture("expected.json")).unwrap();
    let mut people = 0;
    for (photo, f) in expected["fixtures"].as_object().unwrap() {
        for person in f["people"].as_array().unwrap() {
            let keypoints: Vec<Value> = person["world_keypoints"]
                .as_array()
                .unwrap()
                .iter()
                .zip(person["keypoints"].as_array().unwrap())
                .map(|(w, k)| {
                    let mut w = w.clone();
                    w["visibility"] = k["visibility"].clone();
                    w
                })
                .collect();
            let body = post(&client, &server, &json!({"keypoints": keypoints})).await;
            assert!(swapped(&body).is_empty(), "{photo}: {body}");
            people += 1;
        }
    }
    assert!(people >= 8, "{people} people in the fixtures");
}
