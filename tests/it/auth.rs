//! Keys and scopes end to end on the real server: every route and RPC without a token,
//! with the wrong scope and with the right one; teleop keys bound to one robot; per-key
//! rate limits; the loopback-only default and the refusal to start without keys.

use std::path::{Path, PathBuf};

use posebridge::api::grpc::pb;
use posebridge::api::grpc::pb::inference_client::InferenceClient;
use posebridge::api::grpc::pb::teleop_client::TeleopClient;
use posebridge::auth::keys::{append, new_key, KeyRecord};
use posebridge::auth::Scope;
use posebridge::config::{AuthMode, Config};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;

use crate::common;

/// A directory removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        use std::sync::atomic::{AtomicU32, Ordering};
        static N: AtomicU32 = AtomicU32::new(0);
        let p = std::env::temp_dir().join(format!(
            "pb-it-{tag}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A key to write: id, scopes, and an edit of its record (limits, certificate name).
pub type KeySpec<'a> = (&'a str, &'a [Scope], fn(&mut KeyRecord));

/// Writes a keys file with one key per spec and returns the tokens by id.
pub fn keys_file(path: &Path, keys: &[KeySpec]) -> std::collections::HashMap<String, String> {
    keys.iter()
        .map(|(id, scopes, edit)| {
            let (mut record, token) = new_key(id, scopes).unwrap();
            edit(&mut record);
            append(path, &record).unwrap();
            (id.to_string(), token)
        })
        .collect()
}

fn none(_: &mut KeyRecord) {}

pub fn with_token<T>(message: T, token: Option<&str>) -> tonic::Request<T> {
    let mut r = tonic::Request::new(message);
    if let Some(t) = token {
        r.metadata_mut()
            .insert("authorization", format!("Bearer {t}").parse().unwrap());
    }
    r
}

fn teleop_config(robot: &str) -> pb::TeleopRequest {
    pb::TeleopRequest {
        msg: Some(pb::teleop_request::Msg::Config(pb::SessionConfig {
            robot: robot.to_string(),
            client_id: "auth-test".into(),
            ..Default::default()
        })),
    }
}

/// An open teleop stream: its first reply, its sender, and its replies (kept, so the
/// session lives until this is dropped).
type OpenStream = (
    pb::TeleopReply,
    mpsc::Sender<pb::TeleopRequest>,
    tonic::Streaming<pb::TeleopReply>,
);

/// Opens a teleop stream for `robot` and returns the first reply (or the refusal).
async fn open_teleop(
    url: String,
    robot: &str,
    token: Option<&str>,
) -> Result<OpenStream, tonic::Status> {
    let mut client = TeleopClient::connect(url).await.unwrap();
    let (tx, rx) = mpsc::channel(8);
    tx.send(teleop_config(robot)).await.unwrap();
    let mut replies = client
        .stream(with_token(ReceiverStream::new(rx), token))
        .await?
        .into_inner();
    let first = replies.message().await?.expect("a first reply");
    Ok((first, tx, replies))
}

struct Keyed {
    server: common::FullServer,
    tokens: std::collections::HashMap<String, String>,
    _dir: TempDir,
}

async fn keyed_server() -> Keyed {
    let dir = TempDir::new("auth");
    let path = dir.0.join("keys.toml");
    let tokens = keys_file(
        &path,
        &[
            ("operator", &[Scope::Infer], none),
            ("so101-rc", &[Scope::Teleop(Some("so101".into()))], none),
            ("any-rc", &[Scope::Teleop(None)], none),
            ("safety", &[Scope::Estop], none),
            ("ops", &[Scope::Admin], none),
            ("limited", &[Scope::Infer], |r| {
                r.rate_per_s = Some(1.0);
                r.burst = Some(2);
            }),
            ("one-session", &[Scope::Teleop(None)], |r| {
                r.max_sessions = Some(1);
            }),
        ],
    );
    let mut config = common::test_config();
    config.auth.keys_file = Some(path);
    // Sessions start from home (the tests send no measured state).
    config.teleop.allow_home_start = true;
    let server = common::serve_all(config, true).await;
    Keyed {
        server,
        tokens,
        _dir: dir,
    }
}

impl Keyed {
    fn token(&self, id: &str) -> Option<&str> {
        Some(self.tokens[id].as_str())
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.server.http)
    }
}

async fn rest(
    k: &Keyed,
    method: &str,
    path: &str,
    token: Option<&str>,
) -> (u16, reqwest::header::HeaderMap, serde_json::Value) {
    let client = reqwest::Client::new();
    let mut request = match method {
        "GET" => client.get(k.url(path)),
        _ => client.post(k.url(path)),
    };
    if path == "/v1/frames" {
        request = request
            .header("content-type", "image/jpeg")
            .body(common::fixture("astronaut.jpg"));
    } else if path == "/v1/keypoints" {
        request = request
            .header("content-type", "application/json")
            .body("{}");
    }
    if let Some(t) = token {
        request = request.bearer_auth(t);
    }
    let response = request.send().await.unwrap();
    let status = response.status().as_u16();
    let headers = response.headers().clone();
    let text = response.text().await.unwrap();
    let body = serde_json::from_str(&text).unwrap_or(serde_json::Value::String(text));
    (status, headers, body)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_route_and_rpc_needs_its_scope() {
    let k = keyed_server().await;
    // (method, path, a key with the scope, a key without it, the missing scope)
    let routes = [
        ("POST", "/v1/frames", "operator", "so101-rc", "infer"),
        ("POST", "/v1/keypoints", "operator", "ops", "infer"),
        ("GET", "/v1/robots", "operator", "safety", "infer"),
        ("GET", "/openapi.json", "operator", "safety", "infer"),
        ("GET", "/docs/", "operator", "safety", "infer"),
        ("GET", "/metrics", "ops", "operator", "admin"),
    ];
    for (method, path, good, bad, scope) in routes {
        let (status, headers, body) = rest(&k, method, path, None).await;
        assert_eq!(status, 401, "{path} without a token: {body}");
        assert_eq!(body["kind"], "unauthenticated", "{path}");
        assert_eq!(headers["www-authenticate"], "Bearer");
        if method == "POST" {
            // Refused before the body was read: the connection closes, and says so.
            assert_eq!(headers["connection"], "close", "{path}");
        } else {
            assert!(
                headers.get("connection").is_none(),
                "{path}: nothing unread, kept"
            );
        }
        let (status, _, body) = rest(&k, method, path, Some("pb.operator.nonsense")).await;
        assert_eq!(
            (status, body["kind"].as_str()),
            (401, Some("unauthenticated"))
        );
        let (status, _, body) = rest(&k, method, path, k.token(bad)).await;
        assert_eq!(status, 403, "{path} with {bad}: {body}");
        assert_eq!(body["kind"], "forbidden");
        let message = body["error"].as_str().unwrap();
        assert!(
            message.contains(scope) && message.contains(bad),
            "{message}"
        );
        let (status, _, body) = rest(&k, method, path, k.token(good)).await;
        // /v1/keypoints with `{}` is a 422 from the handler: past authorization.
        let expected = if path == "/v1/keypoints" { 422 } else { 200 };
        assert_eq!(status, expected, "{path} with {good}: {body}");
    }
    // Any key sees the models' names; only `admin` their paths and checksums.
    let (status, _, body) = rest(&k, "GET", "/v1/models", None).await;
    assert_eq!(status, 401, "{body}");
    let (status, _, body) = rest(&k, "GET", "/v1/models", k.token("so101-rc")).await;
    assert_eq!(status, 200, "{body}");
    let model = &body["models"][0];
    assert!(
        model["name"].as_str().is_some_and(|n| !n.is_empty()),
        "{model}"
    );
    assert_eq!(
        (model["path"].as_str(), model["sha256"].as_str()),
        (Some(""), Some("")),
        "{model}"
    );
    let (_, _, body) = rest(&k, "GET", "/v1/models", k.token("ops")).await;
    let model = &body["models"][0];
    assert!(
        model["path"].as_str().unwrap().ends_with(".onnx"),
        "{model}"
    );
    assert_eq!(model["sha256"].as_str().unwrap().len(), 64, "{model}");
    // Probes stay open.
    for path in ["/healthz", "/readyz"] {
        assert_eq!(rest(&k, "GET", path, None).await.0, 200, "{path}");
    }
    // Refusals are counted by reason, never by key.
    let (_, _, metrics) = rest(&k, "GET", "/metrics", k.token("ops")).await;
    let metrics = metrics.as_str().unwrap();
    for reason in ["missing", "malformed", "forbidden"] {
        let series =
            format!("posebridge_auth_refusals_total{{reason=\"{reason}\",transport=\"http\"}}");
        let n = common::metric_value(metrics, &series).unwrap_or(0.0);
        assert!(n >= 1.0, "{series} = {n}");
    }
    assert!(!metrics.contains(k.tokens["ops"].rsplit('.').next().unwrap()));

    // Unary gRPC: the same three answers.
    let mut grpc = InferenceClient::connect(k.server.grpc_url()).await.unwrap();
    let e = grpc
        .list_robots(with_token(pb::ListRobotsRequest {}, None))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unauthenticated, "{e:?}");
    assert_eq!(
        e.metadata().get("posebridge-kind").unwrap(),
        "unauthenticated"
    );
    let e = grpc
        .list_robots(with_token(pb::ListRobotsRequest {}, k.token("so101-rc")))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::PermissionDenied, "{e:?}");
    assert!(e.message().contains("infer"), "{}", e.message());
    assert_eq!(e.metadata().get("posebridge-kind").unwrap(), "forbidden");
    let robots = grpc
        .list_robots(with_token(pb::ListRobotsRequest {}, k.token("operator")))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(robots.robots.len(), 2);
    let e = grpc
        .fill_keypoints(with_token(
            pb::FillKeypointsRequest::default(),
            k.token("ops"),
        ))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::PermissionDenied);
    let models = |token| {
        let mut grpc = grpc.clone();
        async move {
            grpc.list_models(with_token(pb::ListModelsRequest {}, token))
                .await
                .unwrap()
                .into_inner()
                .models
        }
    };
    let plain = models(k.token("safety")).await;
    assert!(plain
        .iter()
        .all(|m| m.file.is_empty() && m.sha256.is_empty()));
    let detailed = models(k.token("ops")).await;
    assert!(detailed.iter().all(|m| m.sha256.len() == 64));
    // Health needs no key (probes).
    let channel = tonic::transport::Channel::from_shared(k.server.grpc_url())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    let h = health
        .check(tonic_health::pb::HealthCheckRequest {
            service: String::new(),
        })
        .await
        .unwrap();
    assert_eq!(h.into_inner().status, 1);

    // Teleop: a key for one robot opens that robot only; teleop:* opens any; others none.
    let url = k.server.teleop_url();
    let e = open_teleop(url.clone(), "so101", None).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::Unauthenticated);
    let (first, _so101, _r1) = open_teleop(url.clone(), "so101", k.token("so101-rc"))
        .await
        .unwrap();
    assert!(matches!(first.msg, Some(pb::teleop_reply::Msg::Started(_))));
    let e = open_teleop(url.clone(), "ur5e", k.token("so101-rc"))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::PermissionDenied);
    assert!(e.message().contains("teleop:ur5e"), "{}", e.message());
    let (first, _ur5e, _r2) = open_teleop(url.clone(), "ur5e", k.token("any-rc"))
        .await
        .unwrap();
    assert!(matches!(first.msg, Some(pb::teleop_reply::Msg::Started(_))));
    for key in ["operator", "safety", "ops"] {
        let e = open_teleop(url.clone(), "ur5e", k.token(key))
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::PermissionDenied, "{key}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn per_key_rate_limits_answer_429_with_retry_after() {
    let k = keyed_server().await;
    // Burst 2 at 1/s: two pass, the third is refused with the key's limit named.
    for _ in 0..2 {
        assert_eq!(
            rest(&k, "GET", "/v1/robots", k.token("limited")).await.0,
            200
        );
    }
    let (status, headers, body) = rest(&k, "GET", "/v1/robots", k.token("limited")).await;
    assert_eq!(status, 429, "{body}");
    assert_eq!(body["kind"], "rate_limited");
    assert!(
        body["error"]
            .as_str()
            .unwrap()
            .contains("1 requests per second"),
        "{body}"
    );
    assert_eq!(headers["retry-after"], "1");
    // Another key is unaffected.
    assert_eq!(
        rest(&k, "GET", "/v1/robots", k.token("operator")).await.0,
        200
    );
    // The same bucket limits gRPC.
    let mut grpc = InferenceClient::connect(k.server.grpc_url()).await.unwrap();
    let e = grpc
        .list_robots(with_token(pb::ListRobotsRequest {}, k.token("limited")))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::ResourceExhausted);
    assert_eq!(e.metadata().get("posebridge-kind").unwrap(), "rate_limited");
    // Teleop sessions per key: the second at once is refused, naming the limit.
    let url = k.server.teleop_url();
    let first = open_teleop(url.clone(), "so101", k.token("one-session"))
        .await
        .unwrap();
    let e = open_teleop(url.clone(), "ur5e", k.token("one-session"))
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e:?}");
    assert!(
        e.message().contains("1 open teleop sessions"),
        "{}",
        e.message()
    );
    drop(first);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
    loop {
        match open_teleop(url.clone(), "ur5e", k.token("one-session")).await {
            Ok(_) => break,
            Err(e) if std::time::Instant::now() < deadline => {
                assert_eq!(e.code(), tonic::Code::ResourceExhausted);
                tokio::time::sleep(std::time::Duration::from_millis(50)).await;
            }
            Err(e) => panic!("the session slot never came back: {e:?}"),
        }
    }
    // After the refill, it passes again.
    tokio::time::sleep(std::time::Duration::from_millis(1100)).await;
    assert_eq!(
        rest(&k, "GET", "/v1/robots", k.token("limited")).await.0,
        200
    );
}

#[test]
fn without_keys_only_loopback_is_served() {
    // The defaults: loopback, no keys: fine (`make run`).
    let c = Config::default();
    assert!(c.validate().is_ok());
    assert!(c.server.http_addr.ip().is_loopback());
    // Any non-loopback listener without keys is refused, naming it.
    let mut c = Config::default();
    c.server.teleop_addr = "0.0.0.0:50052".parse().unwrap();
    let e = c.validate().unwrap_err().to_string();
    assert!(e.contains("server.teleop_addr = 0.0.0.0:50052"), "{e}");
    assert!(
        e.contains("posebridge keys create") && e.contains("auth.mode = \"none\""),
        "{e}"
    );
    // An explicit opt-out, or a keys file, allows it.
    c.auth.mode = AuthMode::None;
    assert!(c.validate().is_ok());
    c.auth.mode = AuthMode::Keys;
    c.auth.keys_file = Some("keys.toml".into());
    assert!(c.validate().is_ok());
}

#[test]
fn the_binary_refuses_a_public_address_without_keys_in_one_line() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_posebridge"))
        .args(["serve", "--http-addr", "0.0.0.0:0"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("refusing to serve server.http_addr = 0.0.0.0:0 without API keys")
            && stderr.contains("posebridge keys create"),
        "{stderr}"
    );
}

#[test]
fn keys_create_prints_the_token_once_and_stores_only_its_hash() {
    let dir = TempDir::new("cli");
    let file = dir.0.join("keys.toml");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_posebridge"))
        .args(["keys", "create", "--file"])
        .arg(&file)
        .args(["--id", "rc-1", "--scopes", "teleop:so101,estop"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let token = String::from_utf8(out.stdout).unwrap();
    let token = token.trim();
    assert!(token.starts_with("pb.rc-1."), "{token}");
    let stored = std::fs::read_to_string(&file).unwrap();
    assert!(!stored.contains(token.rsplit('.').next().unwrap()));
    let store = posebridge::auth::keys::KeyStore::load(&file).unwrap();
    let key = store.verify(token).unwrap();
    assert_eq!(
        key.scopes,
        [Scope::Teleop(Some("so101".into())), Scope::Estop]
    );
    // A bad scope is refused, and nothing is written.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_posebridge"))
        .args(["keys", "create", "--file"])
        .arg(&file)
        .args(["--id", "rc-2", "--scopes", "teleop:*,root"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(out.stdout.is_empty());
    assert_eq!(std::fs::read_to_string(&file).unwrap(), stored);
}

/// The audit log on the real binary: a refused credential and a session's start, e-stop
/// and end are each one JSON line with the key id, client address and robot, never the
/// secret.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_audit_log_has_one_line_per_event_and_no_secret() {
    let dir = TempDir::new("audit");
    let keys = dir.0.join("keys.toml");
    let tokens = keys_file(&keys, &[("rc", &[Scope::Teleop(None)], none)]);
    let config = dir.0.join("config.toml");
    std::fs::write(
        &config,
        format!(
            "[auth]\nkeys_file = {:?}\n[teleop]\nallow_home_start = true\n",
            keys.display().to_string()
        ),
    )
    .unwrap();
    let server =
        crate::process::Process::start_with(&[], &[("POSEBRIDGE_CONFIG", config.as_os_str())]);
    let (http, teleop) = (server.http.clone(), server.teleop.clone());
    let next = |want: &dyn Fn(&serde_json::Value) -> bool| loop {
        let line = server
            .log
            .recv_timeout(std::time::Duration::from_secs(60))
            .expect("the line comes");
        match serde_json::from_str(&line) {
            Ok(v) if want(&v) => return v,
            _ => {}
        }
    };
    let audit = |v: &serde_json::Value| v["target"] == "posebridge::audit";

    let r = reqwest::Client::new()
        .get(format!("http://{http}/v1/robots"))
        .bearer_auth(format!("pb.rc.{}", "0".repeat(64)))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 401);
    let line = next(&audit);
    let f = &line["fields"];
    assert_eq!(
        (f["event"].as_str(), f["detail"].as_str()),
        (Some("refused"), Some("bad_secret")),
        "{line}"
    );
    assert!(
        f["client"].as_str().unwrap().starts_with("127.0.0.1:"),
        "{line}"
    );

    let (started, tx, _replies) =
        open_teleop(format!("http://{teleop}"), "so101", Some(&tokens["rc"]))
            .await
            .unwrap();
    assert!(matches!(
        started.msg,
        Some(pb::teleop_reply::Msg::Started(_))
    ));
    let line = next(&audit);
    assert_eq!(line["fields"]["event"], "session_start", "{line}");
    assert_eq!(line["fields"]["key_id"], "rc");
    assert_eq!(line["fields"]["robot"], "so101");
    tx.send(pb::TeleopRequest {
        msg: Some(pb::teleop_request::Msg::Estop(pb::EStop {
            reason: "test".into(),
        })),
    })
    .await
    .unwrap();
    let line = next(&audit);
    assert_eq!(
        (
            line["fields"]["event"].as_str(),
            line["fields"]["detail"].as_str()
        ),
        (Some("estop"), Some("test")),
        "{line}"
    );
    drop(tx);
    let line = next(&audit);
    assert_eq!(line["fields"]["event"], "session_end", "{line}");
    let secret = tokens["rc"].rsplit('.').next().unwrap().to_string();
    assert!(!line.to_string().contains(&secret));
    drop(server);
}

/// An `estop` key stops a session it does not own (StopAll); a key without `estop` cannot,
/// even one that may drive the robot.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_estop_key_stops_a_session_it_does_not_own() {
    let k = keyed_server().await;
    let (first, tx, mut replies) = open_teleop(k.server.teleop_url(), "so101", k.token("so101-rc"))
        .await
        .unwrap();
    assert!(matches!(first.msg, Some(pb::teleop_reply::Msg::Started(_))));
    let mut grpc = InferenceClient::connect(k.server.grpc_url()).await.unwrap();
    for key in ["operator", "so101-rc", "ops"] {
        let e = grpc
            .stop_all(with_token(
                pb::StopAllRequest {
                    reason: "drill".into(),
                },
                k.token(key),
            ))
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::PermissionDenied, "{key}");
        assert!(e.message().contains("estop"), "{}", e.message());
    }
    let stopped = grpc
        .stop_all(with_token(
            pb::StopAllRequest {
                reason: "drill".into(),
            },
            k.token("safety"),
        ))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(stopped.robot_ids, ["so101"]);
    // The controller's stream sees the stop.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
    loop {
        let reply = tokio::time::timeout(std::time::Duration::from_secs(5), replies.message())
            .await
            .unwrap()
            .unwrap()
            .unwrap();
        if let Some(pb::teleop_reply::Msg::Command(c)) = &reply.msg {
            if c.status.iter().any(|s| s.contains("stop")) {
                break;
            }
        }
        assert!(
            std::time::Instant::now() < deadline,
            "no stop on the stream"
        );
    }
    // The stop is the safety key's: the controller's own teleop key cannot release it.
    tx.send(pb::TeleopRequest {
        msg: Some(pb::teleop_request::Msg::Resume(pb::Resume {})),
    })
    .await
    .unwrap();
    loop {
        let reply = tokio::time::timeout(std::time::Duration::from_secs(5), replies.message())
            .await
            .unwrap()
            .unwrap()
            .unwrap();
        match &reply.msg {
            Some(pb::teleop_reply::Msg::Event(e))
                if e.kind == pb::session_event::Kind::InputRejected as i32 =>
            {
                assert!(e.detail.contains("admin"), "{}", e.detail);
                assert!(e.detail.contains("safety"), "{}", e.detail);
                break;
            }
            Some(pb::teleop_reply::Msg::Event(e)) => {
                assert_ne!(e.kind, pb::session_event::Kind::Resumed as i32, "resumed")
            }
            _ => {}
        }
        assert!(
            std::time::Instant::now() < deadline + std::time::Duration::from_secs(5),
            "no refusal of the resume"
        );
    }
}
