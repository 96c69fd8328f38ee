//! The hostile-input corpus (`tests/corpus/`, listed in `cases.json`): every body is sent
//! to the real server over a real socket and must get exactly its expected status and
//! `kind`; afterwards the server must still answer a good frame. The corpus is committed;
//! `cargo test --test it hostile::generate_corpus -- --ignored` rebuilds it from the
//! fixtures (deterministically); a new case is added in `images.rs` or `requests.rs`.
//! gRPC cases (`route` = `grpc:/service/Method`) carry the expected gRPC code as `status`.

mod images;
mod requests;

use std::path::{Path, PathBuf};

use reqwest::StatusCode;
use serde::{Deserialize, Serialize};

use crate::common;

#[derive(Clone, Debug, Serialize, Deserialize)]
struct Case {
    name: String,
    #[serde(default = "post")]
    method: String,
    route: String,
    content_type: String,
    file: String,
    status: u16,
    kind: Option<String>,
}

fn post() -> String {
    "POST".to_string()
}

fn corpus_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus")
}

fn load() -> Vec<Case> {
    let text = std::fs::read_to_string(corpus_dir().join("cases.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// A case under construction: the body, and what the server must answer.
pub(super) struct Body {
    name: &'static str,
    method: &'static str,
    ext: &'static str,
    route: &'static str,
    content_type: &'static str,
    bytes: Vec<u8>,
    status: u16,
    kind: Option<&'static str>,
}

fn all_cases() -> Vec<Body> {
    let mut v = images::cases();
    v.extend(requests::cases());
    v
}

#[test]
#[ignore = "rewrites tests/corpus/ from the fixtures"]
fn generate_corpus() {
    let dir = corpus_dir();
    std::fs::create_dir_all(&dir).unwrap();
    let mut manifest = Vec::new();
    for b in all_cases() {
        let file = format!("{}.{}", b.name, b.ext);
        std::fs::write(dir.join(&file), &b.bytes).unwrap();
        manifest.push(Case {
            name: b.name.to_string(),
            method: b.method.to_string(),
            route: b.route.to_string(),
            content_type: b.content_type.to_string(),
            file,
            status: b.status,
            kind: b.kind.map(str::to_string),
        });
    }
    let text = serde_json::to_string_pretty(&manifest).unwrap();
    std::fs::write(dir.join("cases.json"), text + "\n").unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_corpus_body_gets_its_status_and_the_server_still_serves() {
    let server = common::serve_all(common::test_config(), true).await;
    let client = reqwest::Client::new();
    let cases = load();
    assert!(cases.len() >= 60, "{} cases", cases.len());
    let mut wrong = Vec::new();
    for c in &cases {
        let body = std::fs::read(corpus_dir().join(&c.file)).unwrap();
        if let Some(path) = c.route.strip_prefix("grpc:") {
            let status = requests::grpc_raw(server.grpc_url(), path, body).await;
            let kind = status
                .metadata()
                .get("posebridge-kind")
                .and_then(|v| v.to_str().ok())
                .map(str::to_string);
            let code = status.code() as u16;
            if code != c.status || (c.kind.is_some() && kind != c.kind) {
                wrong.push(format!(
                    "{}: want gRPC {} {:?}, got {:?} {kind:?}: {}",
                    c.name,
                    c.status,
                    c.kind,
                    status.code(),
                    status.message().chars().take(200).collect::<String>()
                ));
            }
            continue;
        }
        let method = reqwest::Method::from_bytes(c.method.as_bytes()).unwrap();
        let mut req = client
            .request(method, format!("http://{}{}", server.http, c.route))
            .body(body);
        if !c.content_type.is_empty() {
            req = req.header("content-type", &c.content_type);
        }
        let r = req.send().await.unwrap();
        let status = r.status().as_u16();
        let text = r.text().await.unwrap();
        let kind = serde_json::from_str::<serde_json::Value>(&text)
            .ok()
            .and_then(|v| v["kind"].as_str().map(str::to_string));
        // Every refusal is a short JSON body, whatever the request echoed.
        let short = status == 200 || (kind.is_some() && text.len() <= 2048);
        if status != c.status || (c.kind.is_some() && kind != c.kind) || !short {
            wrong.push(format!(
                "{}: want {} {:?}, got {status} {kind:?} ({} bytes): {}",
                c.name,
                c.status,
                c.kind,
                text.len(),
                text.chars().take(200).collect::<String>()
            ));
        }
    }
    assert!(
        wrong.is_empty(),
        "{} of {}:\n{}",
        wrong.len(),
        cases.len(),
        wrong.join("\n")
    );
    // Still serving: health, and a real frame with a person in it.
    let health = client
        .get(format!("http://{}/healthz", server.http))
        .send()
        .await
        .unwrap();
    assert_eq!(health.status(), StatusCode::OK);
    let r = client
        .post(format!("http://{}/v1/frames", server.http))
        .header("content-type", "image/jpeg")
        .body(common::fixture("astronaut.jpg"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let v: serde_json::Value = r.json().await.unwrap();
    assert_eq!(v["people"].as_array().unwrap().len(), 1, "{v}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rotated_and_tagged_frame_gives_the_upright_keypoints() {
    // PNG is lossless, so the oriented pixels are exactly the upright ones and the
    // keypoints must agree to the last digit.
    let server = common::serve(common::test_config(), true).await;
    let client = reqwest::Client::new();
    let (w, h, px) = images::rgb_of_jpeg(&common::fixture("astronaut.jpg"));
    let upright = png_rgb(w as u32, h as u32, &px, None);
    let tagged = png_rgb(h as u32, w as u32, &images::rotate_ccw(w, h, &px), Some(6));
    let untagged = png_rgb(h as u32, w as u32, &images::rotate_ccw(w, h, &px), None);
    let mut answers = Vec::new();
    for body in [upright, tagged, untagged] {
        let r = common::post_frame(&client, &server, "image/png", body).await;
        assert_eq!(r.status(), StatusCode::OK);
        let v: serde_json::Value = r.json().await.unwrap();
        answers.push(v);
    }
    let kp = |v: &serde_json::Value| v["people"][0]["keypoints"].clone();
    assert_eq!(
        (answers[1]["width"].clone(), answers[1]["height"].clone()),
        (w.into(), h.into())
    );
    assert_eq!(kp(&answers[0]), kp(&answers[1]));
    // Without the tag the same pixels are a sideways person: the tag is what made the
    // difference.
    assert_ne!(kp(&answers[0]), kp(&answers[2]));
}

fn png_rgb(w: u32, h: u32, px: &[u8], orientation: Option<u16>) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut e = png::Encoder::new(&mut out, w, h);
        e.set_color(png::ColorType::Rgb);
        e.set_depth(png::BitDepth::Eight);
        let mut wr = e.write_header().unwrap();
        if let Some(o) = orientation {
            wr.write_chunk(png::chunk::ChunkType(*b"eXIf"), &images::exif(o)[6..])
                .unwrap();
        }
        wr.write_image_data(px).unwrap();
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_memory_budget_refuses_at_the_deadline_then_frees() {
    let config = common::test_config();
    let timeout = std::time::Duration::from_millis(config.server.request_timeout_ms);
    let server = common::serve(config, true).await;
    let client = reqwest::Client::new();
    let budget = server.engine.budget();
    // Everything reserved, as if large frames were decoding.
    let held = budget.try_reserve(budget.total()).unwrap();
    let started = std::time::Instant::now();
    let r = common::post_frame(
        &client,
        &server,
        "image/jpeg",
        common::fixture("astronaut.jpg"),
    )
    .await;
    assert_eq!(r.status(), StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(r.headers()["retry-after"], "1");
    let v: serde_json::Value = r.json().await.unwrap();
    assert_eq!(v["kind"], "memory_budget", "{v}");
    // It waited for memory until its deadline, not forever and not zero.
    assert!(started.elapsed() >= timeout);
    let m = common::metrics_text(&client, &server).await;
    assert!(
        m.contains("posebridge_rejections_total{reason=\"memory_budget\"} 1"),
        "{m}"
    );
    drop(held);
    let r = common::post_frame(
        &client,
        &server,
        "image/jpeg",
        common::fixture("astronaut.jpg"),
    )
    .await;
    assert_eq!(r.status(), StatusCode::OK);
    // Every reservation was returned with its response.
    assert_eq!(budget.available(), budget.total());
}
