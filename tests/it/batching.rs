//! Batching on the real models: batched runs equal single runs, the batcher routes each
//! caller's outputs back, and overload and deadlines surface over HTTP as specified.

use crate::common;

use std::time::{Duration, Instant};

use posebridge::batch::{BatchConfig, Batcher};
use posebridge::config::Config;
use posebridge::engine::{POSE_DETECTOR, POSE_LANDMARKS};
use posebridge::metrics::Metrics;
use posebridge::pose::detector::pose_detector;
use posebridge::pose::landmarks;
use posebridge::pose::pipeline::{DETECTOR_OUTPUTS, LANDMARK_OUTPUTS};
use posebridge::runtime::library;
use posebridge::runtime::manifest::Manifest;
use posebridge::runtime::session::{Model, SessionOptions};
use posebridge::vision::image::{decode, FrameFormat};
use posebridge::vision::rect::NormRect;
use reqwest::StatusCode;

fn load(name: &str, roles: &[&str]) -> Model {
    let config = Config::default();
    let (_, env) = library::init(None, config.global_pool()).expect("ONNX Runtime (make setup)");
    let dir = config.models_dir();
    let manifest = Manifest::load(&dir).unwrap();
    Model::load(
        &env,
        &dir,
        &manifest,
        name,
        roles,
        &SessionOptions::default(),
    )
    .unwrap()
}

/// Detector and landmark inputs from three different fixtures.
fn inputs() -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
    let detector = pose_detector(0.5);
    let roi = NormRect {
        x_center: 0.45,
        y_center: 0.6,
        width: 0.9,
        height: 0.9,
        rotation: 0.2,
    };
    let mut det = Vec::new();
    let mut lm = Vec::new();
    for name in [
        "astronaut.png",
        "astronaut_rot90.png",
        "astronaut_small_offcentre.png",
    ] {
        let image = decode(&common::fixture(name), FrameFormat::Png, u64::MAX).unwrap();
        det.push(detector.preprocess(&image).0);
        lm.push(landmarks::preprocess(&image, &roi).0);
    }
    (det, lm)
}

/// Largest difference relative to the value's magnitude (at least 1).
fn max_rel_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / x.abs().max(1.0))
        .fold(0.0, f32::max)
}

#[test]
fn a_batch_of_three_equals_three_single_runs() {
    let (det_inputs, lm_inputs) = inputs();
    for (name, roles, items) in [
        (POSE_DETECTOR, DETECTOR_OUTPUTS, &det_inputs),
        (POSE_LANDMARKS, LANDMARK_OUTPUTS, &lm_inputs),
    ] {
        let mut model = load(name, roles);
        let singles: Vec<_> = items.iter().map(|x| model.run(x).unwrap()).collect();
        let batch: Vec<f32> = items.iter().flatten().copied().collect();
        let batched = model.run(&batch).unwrap();
        for (i, single) in singles.iter().enumerate() {
            for (out, (b, s)) in batched.iter().zip(single).enumerate() {
                assert_eq!(b.shape[0], 3);
                let diff = max_rel_diff(b.item(i), &s.data);
                assert!(diff < 1e-4, "{name} output {out} item {i}: {diff}");
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_batcher_routes_concurrent_callers_on_a_real_model() {
    let (_, lm_inputs) = inputs();
    let mut reference = load(POSE_LANDMARKS, LANDMARK_OUTPUTS);
    let expected: Vec<_> = lm_inputs
        .iter()
        .map(|x| reference.run(x).unwrap())
        .collect();
    let config = BatchConfig {
        max_batch: 4,
        max_queue_delay: Duration::from_millis(20),
        queue_capacity: 64,
        worker_nice: 0,
    };
    let batcher = Batcher::spawn(
        POSE_LANDMARKS,
        vec![load(POSE_LANDMARKS, LANDMARK_OUTPUTS)],
        config,
        Metrics::new(&[]).batch_series(),
    );
    let deadline = Instant::now() + Duration::from_secs(60);
    let calls: Vec<_> = (0..9)
        .map(|i| {
            let (b, input) = (batcher.clone(), lm_inputs[i % 3].clone());
            tokio::spawn(async move { (i, b.infer(input, deadline).await.unwrap()) })
        })
        .collect();
    let mut max_batch = 0;
    for call in calls {
        let (i, got) = call.await.unwrap();
        max_batch = max_batch.max(got.batch_size);
        for (out, want) in got.outputs.iter().zip(&expected[i % 3]) {
            assert!(
                max_rel_diff(out, &want.data) < 1e-4,
                "caller {i} got another caller's output"
            );
        }
    }
    assert!(max_batch > 1, "concurrent callers shared a run");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn overload_is_refused_with_429_and_retry_after() {
    let mut config = common::test_config();
    config.server.max_in_flight = 1;
    let server = common::serve(config, true).await;
    // A fresh connection per request: a 429 is sent before the body is read and the
    // connection closed, which a pooled client could otherwise reuse.
    let client = reqwest::Client::builder()
        .pool_max_idle_per_host(0)
        .build()
        .unwrap();
    let calls: Vec<_> = (0..12)
        .map(|_| {
            let (client, url) = (client.clone(), server.url("/v1/frames"));
            tokio::spawn(async move {
                let r = client
                    .post(url)
                    .header("content-type", "image/png")
                    .body(common::fixture("astronaut.png"));
                let r = r.send().await.unwrap();
                let retry = r
                    .headers()
                    .get("retry-after")
                    .map(|v| v.to_str().unwrap().to_string());
                (
                    r.status(),
                    retry,
                    r.json::<serde_json::Value>().await.unwrap(),
                )
            })
        })
        .collect();
    let (mut ok, mut refused) = (0, 0);
    for call in calls {
        let (status, retry, body) = call.await.unwrap();
        match status {
            StatusCode::OK => ok += 1,
            StatusCode::TOO_MANY_REQUESTS => {
                refused += 1;
                assert_eq!(retry.as_deref(), Some("1"));
                assert_eq!(body["kind"], "overloaded");
            }
            other => panic!("unexpected {other}: {body}"),
        }
    }
    assert!(ok >= 1 && refused >= 1, "ok {ok}, refused {refused}");
    let metrics = common::metrics_text(&client, &server).await;
    assert!(!metrics.contains("posebridge_rejections_total{reason=\"in_flight_full\"} 0"));
    let r = common::post_fixture(&client, &server, "astronaut.png").await;
    assert_eq!(
        r.status(),
        StatusCode::OK,
        "serves again once the flood is over"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frame_whose_deadline_passes_in_the_queue_gets_503_deadline() {
    let mut config = common::test_config();
    // Decoding the fixture alone takes longer than this, so the deadline has passed by the
    // time a worker takes the item; it is dropped without running.
    config.server.request_timeout_ms = 1;
    let server = common::serve(config, true).await;
    let client = reqwest::Client::new();
    let r = common::post_fixture(&client, &server, "astronaut.png").await;
    assert_eq!(r.status(), StatusCode::SERVICE_UNAVAILABLE);
    let body: serde_json::Value = r.json().await.unwrap();
    assert_eq!(body["kind"], "deadline", "{body}");
    let metrics = common::metrics_text(&client, &server).await;
    assert!(
        metrics.contains("posebridge_rejections_total{reason=\"deadline\"} 1"),
        "deadline counted"
    );
}
