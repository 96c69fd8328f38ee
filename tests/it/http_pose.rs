//! `POST /v1/frames` against MediaPipe 0.10.14's own keypoints, over a real socket.

use crate::common;

use posebridge::runtime::backend::{BackendKind, Precision};
use serde_json::Value;

/// Bounds from the issue: mean 2D error ≤ 0.5 % of the long side, visibility within
/// 0.05, world keypoints within 2 cm.
const MAX_MEAN_2D_PERCENT: f64 = 0.5;
const MAX_VISIBILITY_DIFF: f64 = 0.05;
const MAX_WORLD_CM: f64 = 2.0;

fn f(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

struct Errors {
    mean_2d_percent: f64,
    max_2d_percent: f64,
    max_visibility: f64,
    mean_world_cm: f64,
    max_world_cm: f64,
}

fn compare(expected: &Value, got: &Value) -> Errors {
    let long = f(expected, "width").max(f(expected, "height"));
    let (ek, gk) = (
        &expected["people"][0]["keypoints"],
        &got["people"][0]["keypoints"],
    );
    let (ew, gw) = (
        &expected["people"][0]["world_keypoints"],
        &got["people"][0]["world_keypoints"],
    );
    let mut e = Errors {
        mean_2d_percent: 0.0,
        max_2d_percent: 0.0,
        max_visibility: 0.0,
        mean_world_cm: 0.0,
        max_world_cm: 0.0,
    };
    for i in 0..33 {
        assert_eq!(ek[i]["name"], gk[i]["name"]);
        let d2 =
            (f(&ek[i], "x") - f(&gk[i], "x")).hypot(f(&ek[i], "y") - f(&gk[i], "y")) / long * 100.0;
        let dv = (f(&ek[i], "visibility") - f(&gk[i], "visibility")).abs();
        let dw = ["x", "y", "z"]
            .iter()
            .map(|k| (f(&ew[i], k) - f(&gw[i], k)).powi(2))
            .sum::<f64>()
            .sqrt()
            * 100.0;
        e.mean_2d_percent += d2 / 33.0;
        e.max_2d_percent = e.max_2d_percent.max(d2);
        e.max_visibility = e.max_visibility.max(dv);
        e.mean_world_cm += dw / 33.0;
        e.max_world_cm = e.max_world_cm.max(dw);
    }
    e
}

/// `fast` (bf16 detectors): measured worst fixture 5.03 % mean 2D, 0.33 visibility,
/// 25.7 cm world (docs/accuracy.md); the bounds hold that with a margin, so a regression
/// beyond the documented cost fails.
const FAST: Bounds = Bounds {
    mean_2d_percent: 7.0,
    visibility: 0.5,
    world_cm: 40.0,
};
/// `fastest` (bf16 landmarks too): measured worst 5.25 %, 0.62, 30.8 cm.
const FASTEST: Bounds = Bounds {
    mean_2d_percent: 7.0,
    visibility: 0.8,
    world_cm: 45.0,
};

/// How far a configuration may be from MediaPipe on every fixture.
struct Bounds {
    mean_2d_percent: f64,
    visibility: f64,
    world_cm: f64,
}

/// The `exact` tier's bounds (the issue's).
const EXACT: Bounds = Bounds {
    mean_2d_percent: MAX_MEAN_2D_PERCENT,
    visibility: MAX_VISIBILITY_DIFF,
    world_cm: MAX_WORLD_CM,
};

/// ONNX Runtime, named: the default is OpenVINO, whose own test follows.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn keypoints_match_mediapipe_on_every_fixture() {
    let mut c = common::test_config();
    c.runtime.backend = BackendKind::Onnxruntime;
    parity(c, &EXACT).await;
}

fn openvino(precision: Precision) -> posebridge::config::Config {
    let mut c = common::test_config();
    c.runtime.backend = BackendKind::Openvino;
    c.runtime.precision = precision;
    c
}

/// OpenVINO at fp32 holds the same bounds as ONNX Runtime (docs/accuracy.md).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openvino_exact_tier_matches_mediapipe_on_every_fixture() {
    parity(openvino(Precision::Exact), &EXACT).await;
}

/// The bf16 detector moves the landmark crop slightly; the bounds are the measured
/// cost with a margin (docs/accuracy.md).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openvino_fast_tier_stays_within_its_documented_bounds() {
    parity(openvino(Precision::Fast), &FAST).await;
}

/// bf16 landmarks too (docs/accuracy.md).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openvino_fastest_tier_stays_within_its_documented_bounds() {
    parity(openvino(Precision::Fastest), &FASTEST).await;
}

/// Whether this CPU computes bf16, as OpenVINO's device (not a compiled model) reports
/// it; held against the CPU's own flags, so a wrong reading fails on a CPU without bf16.
fn cpu_runs_bf16(library: Option<&std::path::Path>) -> bool {
    let ov = posebridge::runtime::openvino::OpenVino::init(library)
        .expect("OpenVINO loads (run `make setup` first)");
    let capabilities = ov.capabilities().unwrap();
    assert!(capabilities.iter().any(|c| c == "FP32"), "{capabilities:?}");
    let bf16 = capabilities.iter().any(|c| c == "BF16");
    // x86 bf16 needs one of these (OpenVINO's CPU plugin: AVX512_BF16, AMX or AVX2-VNNI-2,
    // whose conversions are avx_ne_convert); without any, a claimed BF16 is wrong.
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let flags: Vec<&str> = cpuinfo
        .lines()
        .find(|l| l.starts_with("flags"))
        .map(|l| l.split_whitespace().collect())
        .unwrap_or_default();
    if cfg!(target_arch = "x86_64") && !flags.is_empty() {
        let has = ["avx512_bf16", "amx_bf16", "avx_ne_convert"]
            .iter()
            .any(|f| flags.contains(f));
        assert!(
            has || !bf16,
            "OpenVINO claims BF16 on a CPU without it: {capabilities:?}"
        );
    }
    bf16
}

async fn parity(config: posebridge::config::Config, bounds: &Bounds) {
    println!(
        "parity: backend {:?}, precision {:?}",
        config.runtime.backend, config.runtime.precision
    );
    let (backend, precision) = (config.runtime.backend, config.runtime.precision);
    let library = config.runtime.openvino_library.clone();
    let server = common::serve(config, true).await;
    // `/v1/models` says which runtime and tier produced what follows, per model.
    let listed = common::get_json(&reqwest::Client::new(), &server, "/v1/models").await;
    for m in listed["models"].as_array().unwrap() {
        assert_eq!(m["backend"], serde_json::to_value(backend).unwrap(), "{m}");
        assert_eq!(
            m["precision"],
            serde_json::to_value(precision).unwrap(),
            "{m}"
        );
        let bf16 = match precision {
            Precision::Exact => false,
            Precision::Fast => m["name"].as_str().unwrap().contains("detection"),
            Precision::Fastest => !m["name"].as_str().unwrap().starts_with("ik_"),
        };
        let requested = if bf16 { "bf16" } else { "f32" };
        assert_eq!(m["requested_element"], requested, "{m}");
        // What runs: bf16 only where the CPU has it; elsewhere the tier runs f32 and says so.
        let runs = if bf16 && cpu_runs_bf16(library.as_deref()) {
            "bf16"
        } else {
            "f32"
        };
        assert_eq!(m["element"], runs, "{m}");
    }
    let expected: Value = serde_json::from_slice(&common::fixture("expected.json")).unwrap();
    let client = reqwest::Client::new();
    println!("| fixture | size | mean 2D error (% long side) | max 2D | max visibility diff | mean world (cm) | max world (cm) |");
    println!("|---|---|---|---|---|---|---|");
    for (name, want) in expected["fixtures"].as_object().unwrap() {
        let media_type = if name.ends_with(".png") {
            "image/png"
        } else {
            "image/jpeg"
        };
        let response =
            common::post_frame(&client, &server, media_type, common::fixture(name)).await;
        assert_eq!(response.status(), 200, "{name}");
        let timing = response.headers()["server-timing"]
            .to_str()
            .unwrap()
            .to_string();
        assert!(
            timing.contains("detect;dur=") && timing.contains("total;dur="),
            "{timing}"
        );
        let got: Value = response.json().await.unwrap();
        assert_eq!(got["width"], want["width"], "{name}");
        assert_eq!(got["height"], want["height"], "{name}");
        let people = want["people"].as_array().unwrap().len();
        assert_eq!(
            got["people"].as_array().unwrap().len(),
            people,
            "{name}: people found"
        );
        if people == 0 {
            println!(
                "| {name} | {}x{} | nobody (as MediaPipe) | | | | |",
                want["width"], want["height"]
            );
            continue;
        }
        assert_eq!(got["people"][0]["keypoints"].as_array().unwrap().len(), 33);
        let e = compare(want, &got);
        println!(
            "| {name} | {}x{} | {:.3} | {:.3} | {:.4} | {:.3} | {:.3} |",
            want["width"],
            want["height"],
            e.mean_2d_percent,
            e.max_2d_percent,
            e.max_visibility,
            e.mean_world_cm,
            e.max_world_cm
        );
        assert!(
            e.mean_2d_percent <= bounds.mean_2d_percent,
            "{name}: mean 2D {:.3}%",
            e.mean_2d_percent
        );
        assert!(
            e.max_visibility <= bounds.visibility,
            "{name}: visibility {:.4}",
            e.max_visibility
        );
        assert!(
            e.max_world_cm <= bounds.world_cm,
            "{name}: world {:.3} cm",
            e.max_world_cm
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn multipart_upload_gives_the_same_keypoints_as_a_raw_body() {
    let server = common::serve(common::test_config(), true).await;
    let client = reqwest::Client::new();
    let bytes = common::fixture("astronaut.jpg");
    let raw: Value = common::post_frame(&client, &server, "image/jpeg", bytes.clone())
        .await
        .json()
        .await
        .unwrap();
    let part = reqwest::multipart::Part::bytes(bytes)
        .file_name("frame.jpg")
        .mime_str("image/jpeg")
        .unwrap();
    let form = reqwest::multipart::Form::new()
        .text("note", "ignored")
        .part("image", part);
    let response = client
        .post(server.url("/v1/frames"))
        .multipart(form)
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), 200);
    let multipart: Value = response.json().await.unwrap();
    assert_eq!(raw["people"], multipart["people"]);
}
