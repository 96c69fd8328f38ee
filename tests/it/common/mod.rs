//! Shared test helpers: a real server on a loopback port-0 socket. (Also compiled into
//! posebridge-ros2's tests, so what needs this crate's binary or h2 lives beside it:
//! `h2raw.rs`, `process.rs`.)

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use posebridge::api::http::{app, AppState};
use posebridge::config::Config;
use posebridge::engine::{Engine, MODEL_NAMES};
use posebridge::metrics::Metrics;

pub fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pose")
}

pub fn fixture(name: &str) -> Vec<u8> {
    std::fs::read(fixtures().join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// A small config for tests: one worker per model keeps model loading cheap.
pub fn test_config() -> Config {
    let mut c = Config::default();
    c.runtime.workers = 1;
    c
}

pub struct Server {
    pub addr: SocketAddr,
    pub engine: Arc<Engine>,
    pub metrics: Arc<Metrics>,
}

impl Server {
    pub fn url(&self, path: &str) -> String {
        format!("http://{}{}", self.addr, path)
    }
}

/// Loads the real models and serves the real router on 127.0.0.1:0. `warm` controls
/// whether the engine is warmed (ready) before the server is returned.
pub async fn serve(config: Config, warm: bool) -> Server {
    let metrics = Arc::new(Metrics::new(&MODEL_NAMES));
    let engine = Arc::new(
        Engine::load(&config, metrics.clone()).expect("engine loads (run `make setup` first)"),
    );
    if warm {
        engine.warm_up().await.expect("warm-up");
    }
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let router = app(AppState {
        engine: engine.clone(),
        metrics: metrics.clone(),
        operators: Arc::new(posebridge::api::http::operator::Operators::new(
            Arc::new(posebridge::teleop::sessions::Sessions::new(engine.clone())),
            tokio_util::sync::CancellationToken::new(),
        )),
    });
    tokio::spawn(async move { axum::serve(listener, router).await.unwrap() });
    Server {
        addr,
        engine,
        metrics,
    }
}

/// POSTs `body` to `/v1/frames` with `media_type`.
pub async fn post_frame(
    client: &reqwest::Client,
    server: &Server,
    media_type: &str,
    body: Vec<u8>,
) -> reqwest::Response {
    client
        .post(server.url("/v1/frames"))
        .header("content-type", media_type)
        .body(body)
        .send()
        .await
        .unwrap()
}

/// The server's `/metrics` text.
pub async fn metrics_text(client: &reqwest::Client, server: &Server) -> String {
    client
        .get(server.url("/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap()
}

/// POSTs a fixture image to `/v1/frames`, typed by its extension.
pub async fn post_fixture(
    client: &reqwest::Client,
    server: &Server,
    name: &str,
) -> reqwest::Response {
    let media_type = if name.ends_with(".png") {
        "image/png"
    } else {
        "image/jpeg"
    };
    post_frame(client, server, media_type, fixture(name)).await
}

/// GETs `path` and parses the JSON body.
pub async fn get_json(client: &reqwest::Client, server: &Server, path: &str) -> serde_json::Value {
    client
        .get(server.url(path))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

/// The whole service (REST, gRPC, teleop) on three loopback port-0 listeners.
pub struct FullServer {
    pub http: SocketAddr,
    pub grpc: SocketAddr,
    pub teleop: SocketAddr,
    pub engine: Arc<Engine>,
    pub metrics: Arc<Metrics>,
    pub shutdown: tokio_util::sync::CancellationToken,
    pub done: tokio::task::JoinHandle<Result<(), posebridge::server::ServeError>>,
}

impl FullServer {
    pub fn grpc_url(&self) -> String {
        format!("http://{}", self.grpc)
    }

    pub fn teleop_url(&self) -> String {
        format!("http://{}", self.teleop)
    }
}

/// Starts every listener through `posebridge::server::serve`, as `main` does.
pub async fn serve_all(config: Config, warm: bool) -> FullServer {
    serve_on(config, bind_loopback().await, warm).await
}

/// Three loopback port-0 listeners (REST, gRPC, teleop), bound before the server's
/// config is written (replicas that must know each other's addresses).
pub async fn bind_loopback() -> posebridge::server::Listeners {
    let loopback: SocketAddr = "127.0.0.1:0".parse().unwrap();
    posebridge::server::Listeners::bind_addrs(loopback, loopback, loopback)
        .await
        .unwrap()
}

/// Serves `config` on `listeners` (from [`bind_loopback`]).
pub async fn serve_on(
    config: Config,
    listeners: posebridge::server::Listeners,
    warm: bool,
) -> FullServer {
    let metrics = Arc::new(Metrics::new(&MODEL_NAMES));
    let engine = Arc::new(
        Engine::load(&config, metrics.clone()).expect("engine loads (run `make setup` first)"),
    );
    if warm {
        engine.warm_up().await.expect("warm-up");
    }
    let (http, grpc, teleop) = listeners.addrs().unwrap();
    let shutdown = tokio_util::sync::CancellationToken::new();
    let done = tokio::spawn(posebridge::server::serve(
        engine.clone(),
        metrics.clone(),
        listeners,
        shutdown.clone(),
    ));
    FullServer {
        http,
        grpc,
        teleop,
        engine,
        metrics,
        shutdown,
        done,
    }
}

/// The `/metrics` text of the REST listener at `addr` (no key).
pub async fn metrics_at(addr: SocketAddr) -> String {
    reqwest::get(format!("http://{addr}/metrics"))
        .await
        .unwrap()
        .text()
        .await
        .unwrap()
}

/// The value of a metric line (`name{labels} value`) in `/metrics` text.
pub fn metric_value(text: &str, series: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(series)?.trim().parse().ok())
}

/// A person facing the camera with the right arm reaching forward (world metres), as
/// gRPC keypoints; the right wrist at `wrist_x`.
pub fn pb_right_arm(wrist_x: f32) -> Vec<posebridge::api::grpc::pb::Keypoint3> {
    let k = |name: &str, x, y, z| posebridge::api::grpc::pb::Keypoint3 {
        name: name.to_string(),
        x,
        y,
        z,
        visibility: None,
    };
    vec![
        k("left_shoulder", 0.2, -0.5, 0.0),
        k("right_shoulder", -0.2, -0.5, 0.0),
        k("left_hip", 0.1, 0.0, 0.0),
        k("right_hip", -0.1, 0.0, 0.0),
        k("right_elbow", -0.22, -0.3, -0.2),
        k("right_wrist", wrist_x, -0.35, -0.45),
    ]
}
