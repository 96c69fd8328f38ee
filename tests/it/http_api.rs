//! The REST surface over a real socket: bad input, readiness, models, metrics, OpenAPI.

use crate::common;

use std::io::Cursor;

use reqwest::{Client, StatusCode};
use serde_json::Value;

/// A small valid frame, so that "the next request still succeeds" is cheap to check.
fn small_png() -> Vec<u8> {
    let img = image::RgbImage::from_pixel(64, 48, image::Rgb([90, 120, 150]));
    let mut out = Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

async fn still_serves(client: &Client, server: &common::Server) {
    let r = common::post_frame(client, server, "image/png", small_png()).await;
    assert_eq!(
        r.status(),
        StatusCode::OK,
        "the server keeps serving after a bad request"
    );
    let body: Value = r.json().await.unwrap();
    assert_eq!(body["people"], serde_json::json!([]));
}

async fn expect_error(
    response: reqwest::Response,
    status: StatusCode,
    kind: &str,
    field: Option<&str>,
) {
    assert_eq!(response.status(), status, "kind {kind}");
    let body: Value = response.json().await.unwrap();
    assert_eq!(body["kind"], kind, "{body}");
    assert!(
        body["error"].as_str().is_some_and(|s| !s.is_empty()),
        "{body}"
    );
    match field {
        Some(f) => assert_eq!(body["field"], f, "{body}"),
        None => assert!(body.get("field").is_none(), "{body}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_bad_body_gets_its_status_and_the_server_goes_on() {
    let mut config = common::test_config();
    config.server.max_body_bytes = 128 * 1024;
    config.pose.max_pixels = 100_000;
    let server = common::serve(config, true).await;
    // A fresh connection per request: after refusing a body unread the server closes the
    // connection, and a pooled client could otherwise reuse the closed socket.
    let client = Client::builder().pool_max_idle_per_host(0).build().unwrap();
    let frames = server.url("/v1/frames");

    let raw = |media_type: &str, body: Vec<u8>| {
        client
            .post(&frames)
            .header("content-type", media_type)
            .body(body)
    };
    let cases: Vec<(reqwest::RequestBuilder, StatusCode, &str, Option<&str>)> = vec![
        (
            raw("text/plain", "hello".into()),
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            Some("content-type"),
        ),
        (
            client.post(&frames).body(small_png()),
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            Some("content-type"),
        ),
        (
            raw("image/jpeg", vec![0u8; 200 * 1024]),
            StatusCode::PAYLOAD_TOO_LARGE,
            "payload_too_large",
            Some("body"),
        ),
        (
            raw("image/jpeg", b"definitely not a jpeg".to_vec()),
            StatusCode::UNPROCESSABLE_ENTITY,
            "undecodable",
            Some("image"),
        ),
        (
            raw("image/png", common::fixture("astronaut.jpg")),
            StatusCode::UNPROCESSABLE_ENTITY,
            "undecodable",
            Some("image"),
        ),
        (
            raw("image/png", Vec::new()),
            StatusCode::UNPROCESSABLE_ENTITY,
            "empty_body",
            Some("body"),
        ),
        // 512×512 = 262144 pixels against a limit of 100000, refused from the header.
        (
            raw("image/jpeg", common::fixture("astronaut.jpg")),
            StatusCode::UNPROCESSABLE_ENTITY,
            "too_many_pixels",
            Some("image"),
        ),
        (
            raw(
                "multipart/form-data; boundary=xyz",
                "--xyz\r\ngarbage".into(),
            ),
            StatusCode::BAD_REQUEST,
            "malformed_multipart",
            Some("body"),
        ),
        (
            raw("multipart/form-data", "no boundary".into()),
            StatusCode::BAD_REQUEST,
            "malformed_multipart",
            Some("body"),
        ),
        (
            client
                .post(&frames)
                .multipart(reqwest::multipart::Form::new().text("other", "x")),
            StatusCode::BAD_REQUEST,
            "missing_image_part",
            Some("image"),
        ),
        (
            client.post(&frames).multipart(
                reqwest::multipart::Form::new().part(
                    "image",
                    reqwest::multipart::Part::bytes(b"abc".to_vec())
                        .mime_str("text/plain")
                        .unwrap(),
                ),
            ),
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            Some("content-type"),
        ),
        (
            client.post(&frames).multipart(
                reqwest::multipart::Form::new().part(
                    "image",
                    reqwest::multipart::Part::bytes(vec![7u8; 200 * 1024])
                        .mime_str("image/png")
                        .unwrap(),
                ),
            ),
            StatusCode::PAYLOAD_TOO_LARGE,
            "payload_too_large",
            Some("body"),
        ),
    ];
    for (request, status, kind, field) in cases {
        expect_error(request.send().await.unwrap(), status, kind, field).await;
        still_serves(&client, &server).await;
    }

    // A body without Content-Length (chunked) is capped while it streams.
    let chunks: Vec<Result<Vec<u8>, std::io::Error>> =
        (0..30).map(|_| Ok(vec![0u8; 8 * 1024])).collect();
    let streamed = reqwest::Body::wrap_stream(futures::stream::iter(chunks));
    let r = client
        .post(&frames)
        .header("content-type", "image/jpeg")
        .body(streamed)
        .send()
        .await
        .unwrap();
    expect_error(
        r,
        StatusCode::PAYLOAD_TOO_LARGE,
        "payload_too_large",
        Some("body"),
    )
    .await;
    still_serves(&client, &server).await;

    let r = client.get(server.url("/v1/nope")).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::NOT_FOUND);
    let r = client.get(&frames).send().await.unwrap();
    assert_eq!(r.status(), StatusCode::METHOD_NOT_ALLOWED);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn not_ready_until_warm() {
    let server = common::serve(common::test_config(), false).await;
    let client = Client::new();
    assert_eq!(
        client
            .get(server.url("/healthz"))
            .send()
            .await
            .unwrap()
            .status(),
        StatusCode::OK
    );
    let r = client.get(server.url("/readyz")).send().await.unwrap();
    assert_eq!(
        r.headers().get("retry-after").map(|v| v.to_str().unwrap()),
        Some("1")
    );
    expect_error(r, StatusCode::SERVICE_UNAVAILABLE, "not_ready", None).await;
    let r = common::post_frame(&client, &server, "image/png", small_png()).await;
    expect_error(r, StatusCode::SERVICE_UNAVAILABLE, "not_ready", None).await;
    let metrics = common::metrics_text(&client, &server).await;
    assert!(metrics.contains("posebridge_ready 0"));

    server.engine.warm_up().await.unwrap();
    assert_eq!(
        client
            .get(server.url("/readyz"))
            .send()
            .await
            .unwrap()
            .status(),
        StatusCode::OK
    );
    still_serves(&client, &server).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn models_metrics_and_openapi() {
    let server = common::serve(common::test_config(), true).await;
    let client = Client::new();
    let models: Value = common::get_json(&client, &server, "/v1/models").await;
    let names: Vec<&str> = models["models"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "pose_detection",
            "pose_landmark_full",
            "palm_detection_full",
            "hand_landmark_full",
            "ik_mlp_posebridge",
            "ik_mlp_posebridge_seq"
        ]
    );
    for m in models["models"].as_array().unwrap() {
        assert_eq!(m["sha256"].as_str().unwrap().len(), 64);
        assert_eq!(m["licence"], "Apache-2.0");
        if !m["name"].as_str().unwrap().starts_with("ik_") {
            assert_eq!(m["source"]["wheel"], "mediapipe==0.10.14");
        } else {
            assert_eq!(m["source"]["trained_by"], "tools/train_ik_mlp.py");
        }
    }

    still_serves(&client, &server).await;
    let r = client.get(server.url("/metrics")).send().await.unwrap();
    assert!(r.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/plain"));
    let text = r.text().await.unwrap();
    for needle in [
        "posebridge_http_requests_total{route=\"/v1/frames\",status=\"200\"}",
        "posebridge_inference_duration_seconds_count{model=\"pose_detection\"}",
        "posebridge_batch_size_bucket{model=\"pose_landmark_full\",le=\"1\"}",
        "posebridge_stage_duration_seconds_count{stage=\"decode\"}",
        "posebridge_ready 1",
        "process_resident_memory_bytes",
    ] {
        assert!(text.contains(needle), "metrics lack {needle}");
    }

    let doc: Value = common::get_json(&client, &server, "/openapi.json").await;
    assert!(doc["paths"]["/v1/frames"]["post"].is_object());
    assert!(doc["components"]["schemas"]["FrameAnalysis"].is_object());
    let ui = client.get(server.url("/docs/")).send().await.unwrap();
    assert_eq!(ui.status(), StatusCode::OK);
}

#[test]
fn a_corrupt_model_is_refused_at_load() {
    let dir = std::env::temp_dir().join(format!("pb-corrupt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    for entry in std::fs::read_dir(&models).unwrap() {
        let path = entry.unwrap().path();
        std::fs::copy(&path, dir.join(path.file_name().unwrap())).unwrap();
    }
    let target = dir.join("pose_landmark_full.onnx");
    let mut bytes = std::fs::read(&target).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xff;
    std::fs::write(&target, bytes).unwrap();
    let mut config = common::test_config();
    config.runtime.models_dir = Some(dir.clone());
    let metrics = std::sync::Arc::new(posebridge::metrics::Metrics::new(&[]));
    let err = posebridge::engine::Engine::load(&config, metrics)
        .err()
        .expect("corrupt model refused");
    let msg = err.to_string();
    assert!(
        msg.contains("checksum mismatch") && msg.contains("pose_landmark_full"),
        "{msg}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_response_carries_a_request_id_and_a_sane_client_id_is_kept() {
    let server = common::serve(common::test_config(), true).await;
    let client = reqwest::Client::new();
    let a = client.get(server.url("/healthz")).send().await.unwrap();
    let b = client.get(server.url("/healthz")).send().await.unwrap();
    let id = |r: &reqwest::Response| r.headers()["x-request-id"].to_str().unwrap().to_string();
    assert_ne!(id(&a), id(&b), "a new id per request");
    let mine = client
        .get(server.url("/readyz"))
        .header("x-request-id", "op-station-7/frame-42")
        .send()
        .await
        .unwrap();
    assert_eq!(id(&mine), "op-station-7/frame-42");
    let bad = client
        .get(server.url("/readyz"))
        .header("x-request-id", "x".repeat(200))
        .send()
        .await
        .unwrap();
    assert!(id(&bad).len() < 40, "an unusable id is replaced");
}
