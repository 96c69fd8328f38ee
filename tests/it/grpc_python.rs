//! A third-party client: Python `grpcio` stubs generated from `proto/` (by grpcio-tools)
//! make unary calls and hold a teleop stream against the real server. The venv comes from
//! `tools/requirements-grpc.txt` (`make test` creates it).

use crate::common;

use std::path::Path;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_grpcio_client_generated_from_the_proto_works() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = root.join("tools/.venv-grpc/bin/python");
    assert!(
        python.exists(),
        "{} is missing: run `make grpc-venv` (make test does)",
        python.display()
    );
    let server = common::serve_all(common::test_config(), true).await;
    let out = tokio::process::Command::new(&python)
        .arg(root.join("tests/python/grpc_client.py"))
        .args(["--grpc", &server.grpc.to_string()])
        .args(["--teleop", &server.teleop.to_string()])
        .arg("--frame")
        .arg(common::fixtures().join("astronaut.jpg"))
        .output()
        .await
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "python client failed:\n{stdout}\n{stderr}"
    );
    let summary: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(
        summary["stream"]["inputs"],
        serde_json::json!([1, 2, 3, 4, 5])
    );
}
