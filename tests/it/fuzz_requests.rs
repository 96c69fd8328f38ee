//! Property-based fuzzing of the request parsers on stable Rust (proptest), through the
//! real router in process (the models loaded once): JSON bodies for `/v1/keypoints`
//! (seeded by the committed corpus's JSON cases) and multipart bodies for `/v1/frames`,
//! mutated by byte (flips, cuts, splices, copies) and by token (a number replaced by an
//! extreme or a value of another type); and protobuf request messages through their
//! decoding and conversion. Properties: no panic; every answer is one the API documents
//! for bad input (never a 5xx); every refusal is a JSON body of at most 2 KB with a
//! `kind` and an `error`.
//!
//! Bounded in CI by proptest's default 256 cases a property; longer by hand, e.g.
//! `PROPTEST_CASES=20000 cargo test --test it fuzz_requests::` (docs/reliability.md).

use std::path::Path;
use std::sync::{Arc, OnceLock};

use posebridge::api::grpc::{convert, pb};
use posebridge::api::http::{app, AppState};
use posebridge::engine::{Engine, MODEL_NAMES};
use posebridge::metrics::Metrics;
use proptest::prelude::*;
use prost::Message;
use tower::ServiceExt;

use crate::common;
use crate::fuzz_decode::{apply, mutation, small_jpeg, Mutation};

/// The router on a loaded, warm engine, and the runtime it runs on (shared by every case).
fn router() -> &'static (tokio::runtime::Runtime, axum::Router) {
    static ROUTER: OnceLock<(tokio::runtime::Runtime, axum::Router)> = OnceLock::new();
    ROUTER.get_or_init(|| {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .unwrap();
        let router = rt.block_on(async {
            let metrics = Arc::new(Metrics::new(&MODEL_NAMES));
            let engine = Arc::new(Engine::load(&common::test_config(), metrics.clone()).unwrap());
            engine.warm_up().await.unwrap();
            let sessions = Arc::new(posebridge::teleop::sessions::Sessions::new(engine.clone()));
            let operators = Arc::new(posebridge::api::http::operator::Operators::new(
                sessions,
                tokio_util::sync::CancellationToken::new(),
            ));
            app(AppState {
                engine,
                metrics,
                operators,
            })
        });
        (rt, router)
    })
}

/// Sends one request through the router: the status and the body.
fn send(path: &str, content_type: &str, body: Vec<u8>) -> (u16, Vec<u8>) {
    let (rt, router) = router();
    rt.block_on(async {
        let request = axum::http::Request::post(path)
            .header("content-type", content_type)
            .body(axum::body::Body::from(body))
            .unwrap();
        let response = router.clone().oneshot(request).await.unwrap();
        let status = response.status().as_u16();
        let body = axum::body::to_bytes(response.into_body(), 1 << 20)
            .await
            .unwrap();
        (status, body.to_vec())
    })
}

/// The properties every answer must have.
fn check_answer(status: u16, body: &[u8]) -> Result<(), TestCaseError> {
    prop_assert!(
        [200, 400, 404, 413, 415, 422].contains(&status),
        "status {} for bad input: {}",
        status,
        String::from_utf8_lossy(body)
    );
    let json: serde_json::Value = serde_json::from_slice(body)
        .map_err(|e| TestCaseError::fail(format!("{status}: not JSON ({e})")))?;
    if status != 200 {
        prop_assert!(body.len() <= 2048, "a {}-byte refusal", body.len());
        prop_assert!(
            json["kind"].is_string() && json["error"].is_string(),
            "{}",
            json
        );
    }
    Ok(())
}

/// The corpus's JSON bodies for `/v1/keypoints` (small ones: the 1 MB cases are the
/// corpus test's), plus a few valid requests.
fn json_seeds() -> &'static [Vec<u8>] {
    static SEEDS: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
    SEEDS.get_or_init(|| {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus");
        let cases: Vec<serde_json::Value> =
            serde_json::from_str(&std::fs::read_to_string(dir.join("cases.json")).unwrap())
                .unwrap();
        let mut seeds: Vec<Vec<u8>> = cases
            .iter()
            .filter(|c| c["route"] == "/v1/keypoints")
            .map(|c| std::fs::read(dir.join(c["file"].as_str().unwrap())).unwrap())
            .filter(|b| b.len() <= 64 << 10)
            .collect();
        let arm = serde_json::json!([
            {"name": "left_shoulder", "x": 0.2, "y": -0.5, "z": 0.0, "visibility": 0.99},
            {"name": "right_shoulder", "x": -0.2, "y": -0.5, "z": 0.0, "visibility": 0.99},
            {"name": "left_hip", "x": 0.1, "y": 0.0, "z": 0.0},
            {"name": "right_hip", "x": -0.1, "y": 0.0, "z": 0.0},
            {"name": "left_elbow", "x": 0.22, "y": -0.25, "z": -0.05, "visibility": 0.1},
            {"name": "left_wrist", "x": 0.3, "y": -0.02, "z": -0.15, "visibility": 0.97},
        ]);
        seeds.push(
            serde_json::json!({"keypoints": arm})
                .to_string()
                .into_bytes(),
        );
        seeds.push(
            serde_json::json!({"keypoints": arm, "robot": "ur5e", "timestamp": 1.1, "previous": {
                "positions": [0.0, -1.5, 1.5, 0.0, 0.0, 0.0],
                "velocities": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0], "timestamp": 1.0}})
            .to_string()
            .into_bytes(),
        );
        seeds
    })
}

/// Multipart bodies for `/v1/frames`: a small JPEG, with and without a `previous` part.
fn multipart_seed(previous: bool) -> Vec<u8> {
    let mut out = b"--XyZ\r\nContent-Disposition: form-data; name=\"image\"; filename=\"f.jpg\"\r\nContent-Type: image/jpeg\r\n\r\n".to_vec();
    out.extend_from_slice(&small_jpeg());
    out.extend_from_slice(b"\r\n");
    if previous {
        out.extend_from_slice(b"--XyZ\r\nContent-Disposition: form-data; name=\"previous\"\r\nContent-Type: application/json\r\n\r\n{\"positions\": [0.0, -1.5, 1.5, 0.0, 0.0, 0.0], \"timestamp\": 1.0}\r\n");
    }
    out.extend_from_slice(b"--XyZ--\r\n");
    out
}

/// Values a number in a JSON body is replaced by.
const TOKENS: &[&str] = &[
    "1e308",
    "-1e308",
    "1e999",
    "-0",
    "0",
    "5e-324",
    "123456789012345678901234567890",
    "NaN",
    "Infinity",
    "null",
    "true",
    "\"x\"",
    "[]",
    "{}",
    "[1e308]",
    "{\"a\":[{}]}",
    "-",
];

/// The `index`-th number of `text` (wrapping) replaced by `TOKENS[token]`.
fn replace_number(text: &[u8], index: usize, token: usize) -> Vec<u8> {
    let mut spans = Vec::new();
    let mut i = 0;
    while i < text.len() {
        let starts = text[i].is_ascii_digit() || (text[i] == b'-' && i + 1 < text.len());
        if starts {
            let j = i
                + 1
                + text[i + 1..]
                    .iter()
                    .take_while(|c| c.is_ascii_digit() || b".eE+-".contains(*c))
                    .count();
            spans.push((i, j));
            i = j;
        } else {
            i += 1;
        }
    }
    let Some(&(a, b)) = spans.get(index % spans.len().max(1)) else {
        return text.to_vec();
    };
    [
        &text[..a],
        TOKENS[token % TOKENS.len()].as_bytes(),
        &text[b..],
    ]
    .concat()
}

#[derive(Clone, Debug)]
enum Edit {
    Bytes(Mutation),
    Number { index: usize, token: usize },
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        mutation().prop_map(Edit::Bytes),
        (any::<usize>(), any::<usize>()).prop_map(|(index, token)| Edit::Number { index, token }),
    ]
}

fn edited(mut body: Vec<u8>, edits: &[Edit]) -> Vec<u8> {
    for e in edits {
        body = match e {
            Edit::Bytes(m) => apply(body, m),
            Edit::Number { index, token } => replace_number(&body, *index, *token),
        };
    }
    body
}

/// A valid FillKeypoints message, encoded.
fn fill_seed() -> Vec<u8> {
    pb::FillKeypointsRequest {
        keypoints: common::pb_right_arm(-0.3),
        ..Default::default()
    }
    .encode_to_vec()
}

proptest! {
    #[test]
    fn mutated_keypoints_json_gets_a_documented_answer(
        seed in any::<prop::sample::Index>(),
        edits in prop::collection::vec(edit(), 1..4),
        robot in any::<bool>(),
    ) {
        let seeds = json_seeds();
        let body = edited(seeds[seed.index(seeds.len())].clone(), &edits);
        let path = if robot { "/v1/keypoints?robot=ur5e" } else { "/v1/keypoints" };
        let (status, answer) = send(path, "application/json", body);
        check_answer(status, &answer)?;
    }

    #[test]
    fn mutated_multipart_gets_a_documented_answer(
        previous in any::<bool>(),
        edits in prop::collection::vec(edit(), 1..4),
    ) {
        let body = edited(multipart_seed(previous), &edits);
        let path = if previous { "/v1/frames?robot=ur5e" } else { "/v1/frames" };
        let (status, answer) = send(path, "multipart/form-data; boundary=XyZ", body);
        check_answer(status, &answer)?;
    }

    #[test]
    fn mutated_protobuf_requests_never_panic(
        mutations in prop::collection::vec(mutation(), 1..4),
        bytes in prop::collection::vec(any::<u8>(), 0..256),
    ) {
        let mut seed = fill_seed();
        for m in &mutations {
            seed = apply(seed, m);
        }
        for message in [seed, bytes] {
            if let Ok(r) = pb::FillKeypointsRequest::decode(message.as_slice()) {
                if let Ok(k) = convert::keypoints_request(r) {
                    let _ = k.validate();
                }
            }
            if let Ok(r) = pb::AnalyzeFrameRequest::decode(message.as_slice()) {
                if let Some(c) = r.command {
                    let _ = convert::command_request(c);
                }
                if let Some(h) = &r.hand {
                    let _ = convert::hand_request(h);
                }
            }
        }
    }
}

#[test]
fn the_seeds_are_answered_as_the_corpus_says() {
    // A valid seed gets 200: the harness reaches past the parsers.
    let (status, body) = send(
        "/v1/keypoints",
        "application/json",
        json_seeds().last().unwrap().clone(),
    );
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    let (status, body) = send(
        "/v1/frames",
        "multipart/form-data; boundary=XyZ",
        multipart_seed(false),
    );
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    assert!(replace_number(b"{\"x\": 1.5}", 0, 0) == b"{\"x\": 1e308}");
}
