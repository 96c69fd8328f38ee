//! The `posebridge` binary itself: serving on the embedded defaults, graceful shutdown on
//! SIGTERM, the `pose` command, and the one-line error when a runtime library is missing.

use std::process::Command;
use std::time::Duration;

use crate::process::BIN;

/// `serve` on ONNX Runtime (OpenVINO is the default), on any free port.
const SERVE_ONNX_RUNTIME: [&str; 5] = [
    "serve",
    "--http-addr",
    "127.0.0.1:0",
    "--backend",
    "onnxruntime",
];

#[test]
fn missing_onnx_runtime_is_one_clear_line_and_exit_1() {
    let out = Command::new(BIN)
        .args(SERVE_ONNX_RUNTIME)
        .env("POSEBRIDGE_ORT_LIB", "/nonexistent/libonnxruntime.so")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let last = stderr.lines().last().unwrap_or("");
    assert!(
        last.starts_with("posebridge: ONNX Runtime 1.31.1 shared library not found"),
        "{stderr}"
    );
    assert!(
        last.contains("make setup") && last.contains("POSEBRIDGE_ORT_LIB"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
}

/// OpenVINO is the default backend, so its absence names both ways out.
#[test]
fn missing_openvino_is_one_clear_line_and_exit_1() {
    let out = Command::new(BIN)
        .args(["serve", "--http-addr", "127.0.0.1:0"])
        .env_remove("POSEBRIDGE_BACKEND")
        .env("POSEBRIDGE_OPENVINO_LIB", "/nonexistent/libopenvino_c.so")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    let last = stderr.lines().last().unwrap_or("");
    assert!(
        last.starts_with("posebridge: OpenVINO 2026.5.0 C library not found"),
        "{stderr}"
    );
    assert!(
        last.contains("make setup") && last.contains("POSEBRIDGE_OPENVINO_LIB"),
        "{stderr}"
    );
    assert!(
        last.contains("runtime.backend = \"onnxruntime\""),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn a_bf16_tier_on_onnx_runtime_is_refused_by_name() {
    let out = Command::new(BIN)
        .args(SERVE_ONNX_RUNTIME)
        .args(["--precision", "fast"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("runtime.precision = fast") && stderr.contains("openvino"),
        "{stderr}"
    );
}

#[test]
fn invalid_config_names_the_field() {
    let out = Command::new(BIN)
        .args(["serve", "--max-batch", "0"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("batching.max_batch = 0"), "{stderr}");
}

#[test]
fn pose_command_prints_keypoints() {
    let image = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/pose/astronaut.png"
    );
    let out = Command::new(BIN)
        .args(["pose", image, "--workers", "1"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["people"][0]["keypoints"][13]["name"], "left_elbow");
}

#[test]
fn serve_on_defaults_then_drain_on_sigterm() {
    let mut server = crate::process::Process::start(&[]);
    let health = http_get(&server.http, "/readyz");
    assert!(health.starts_with("HTTP/1.1 200"), "{health}");
    server.terminate();
    let (code, _) = server.wait_exit(Duration::from_secs(10));
    assert!(code.success(), "exit after SIGTERM: {code:?}");
}

/// A minimal HTTP/1.1 GET, so this test needs no client runtime.
fn http_get(addr: &str, path: &str) -> String {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    out
}
