//! The cost of TLS and authentication per request, measured side by side in one run on the
//! real server (not a pass/fail test: `#[ignore]`d, run by hand, numbers in
//! docs/performance.md):
//!
//! `cargo test --release --test it security_cost -- --ignored --nocapture`
//!
//! Four servers (plain/TLS × open/keys), each timed on the same requests, interleaved in
//! rounds so drift on a shared machine spreads evenly: `POST /v1/keypoints` on one
//! kept-alive connection, a teleop command (input → reply) on one open stream, and a
//! request on a new connection each time (the TLS handshake).

use std::time::{Duration, Instant};

use posebridge::api::grpc::pb;
use posebridge::api::grpc::pb::teleop_client::TeleopClient;
use posebridge::auth::Scope;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;

use crate::auth::{keys_file, with_token, TempDir};
use crate::common;
use crate::tls::{grpc_tls, https, write_server_cert, Ca};

struct Variant {
    name: &'static str,
    server: common::FullServer,
    rest: reqwest::Client,
    base: String,
    token: Option<String>,
    teleop: tonic::transport::Channel,
}

const BODY: &str = r#"{"keypoints":[
 {"name":"left_shoulder","x":0.2,"y":-0.5,"z":0.0,"visibility":0.99},
 {"name":"right_shoulder","x":-0.2,"y":-0.5,"z":0.0,"visibility":0.99},
 {"name":"left_hip","x":0.1,"y":0.0,"z":0.0,"visibility":0.99},
 {"name":"right_hip","x":-0.1,"y":0.0,"z":0.0,"visibility":0.99},
 {"name":"left_elbow","x":0.22,"y":-0.25,"z":-0.05,"visibility":0.99},
 {"name":"left_wrist","x":0.3,"y":-0.02,"z":-0.15,"visibility":0.97}]}"#;

async fn variant(name: &'static str, tls: bool, keys: bool, ca: &Ca, dir: &TempDir) -> Variant {
    let mut config = common::test_config();
    config.teleop.allow_home_start = true;
    let mut token = None;
    if keys {
        let path = dir.0.join(format!("{name}-keys.toml"));
        let tokens = keys_file(
            &path,
            &[("bench", &[Scope::Infer, Scope::Teleop(None)], |_| {})],
        );
        token = Some(tokens["bench"].clone());
        config.auth.keys_file = Some(path);
    }
    if tls {
        config.tls.cert_file = Some(dir.0.join("server.crt"));
        config.tls.key_file = Some(dir.0.join("server.key"));
    }
    let server = common::serve_all(config, true).await;
    let (rest, base, teleop) = if tls {
        (
            https(ca, server.http, None),
            format!("https://localhost:{}", server.http.port()),
            grpc_tls(ca, server.teleop, None).await.unwrap(),
        )
    } else {
        let channel = tonic::transport::Channel::from_shared(server.teleop_url())
            .unwrap()
            .connect()
            .await
            .unwrap();
        (
            reqwest::Client::new(),
            format!("http://{}", server.http),
            channel,
        )
    };
    Variant {
        name,
        server,
        rest,
        base,
        token,
        teleop,
    }
}

async fn keypoints(client: &reqwest::Client, v: &Variant) {
    let mut r = client
        .post(format!("{}/v1/keypoints", v.base))
        .header("content-type", "application/json")
        .body(BODY);
    if let Some(t) = &v.token {
        r = r.bearer_auth(t);
    }
    let r = r.send().await.unwrap();
    assert_eq!(r.status(), 200);
    r.bytes().await.unwrap();
}

fn percentile(xs: &mut [f64], p: f64) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[((xs.len() - 1) as f64 * p).round() as usize]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "a measurement, run by hand (docs/performance.md)"]
async fn security_cost() {
    let dir = TempDir::new("cost");
    let ca = Ca::new("bench CA");
    write_server_cert(&dir.0, &ca);
    let mut variants = Vec::new();
    for (name, tls, keys) in [
        ("plain, open", false, false),
        ("plain, key", false, true),
        ("TLS, open", true, false),
        ("TLS, key", true, true),
    ] {
        variants.push(variant(name, tls, keys, &ca, &dir).await);
    }
    // One teleop stream per variant, kept open.
    let mut streams = Vec::new();
    for v in &variants {
        let (tx, rx) = mpsc::channel(4);
        tx.send(pb::TeleopRequest {
            msg: Some(pb::teleop_request::Msg::Config(pb::SessionConfig {
                robot: "so101".into(),
                client_id: "bench".into(),
                hold_timeout_ms: 1000,
                ..Default::default()
            })),
        })
        .await
        .unwrap();
        let mut replies = TeleopClient::new(v.teleop.clone())
            .stream(with_token(ReceiverStream::new(rx), v.token.as_deref()))
            .await
            .unwrap()
            .into_inner();
        replies.message().await.unwrap().unwrap(); // SessionStarted
        streams.push((tx, replies));
    }
    let (rounds, per_round) = (20, 25);
    let mut rest_ms = vec![Vec::new(); variants.len()];
    let mut teleop_ms = vec![Vec::new(); variants.len()];
    let mut connect_ms = vec![Vec::new(); variants.len()];
    let mut t_us = 1u64;
    for round in 0..rounds + 1 {
        for (i, v) in variants.iter().enumerate() {
            for _ in 0..per_round {
                let t = Instant::now();
                keypoints(&v.rest, v).await;
                rest_ms[i].push(t.elapsed().as_secs_f64() * 1e3);
            }
            let (tx, replies) = &mut streams[i];
            for k in 0..per_round {
                t_us += 10_000;
                let t = Instant::now();
                tx.send(pb::TeleopRequest {
                    msg: Some(pb::teleop_request::Msg::Keypoints(pb::KeypointsInput {
                        keypoints: common::pb_right_arm(-0.2 + 0.001 * k as f32),
                        capture_time_us: t_us,
                    })),
                })
                .await
                .unwrap();
                // The input's own command (hold replies from the watchdog are skipped).
                loop {
                    let reply = replies.message().await.unwrap().unwrap();
                    if let Some(pb::teleop_reply::Msg::Command(c)) = reply.msg {
                        if c.capture_time_us == t_us {
                            break;
                        }
                    }
                }
                teleop_ms[i].push(t.elapsed().as_secs_f64() * 1e3);
            }
            // New connections: a fresh client each time (handshake included).
            for _ in 0..5 {
                let fresh = if v.base.starts_with("https") {
                    https(&ca, v.server.http, None)
                } else {
                    reqwest::Client::new()
                };
                let t = Instant::now();
                keypoints(&fresh, v).await;
                connect_ms[i].push(t.elapsed().as_secs_f64() * 1e3);
            }
            if round == 0 {
                // The first round warms every path; it is not counted.
                rest_ms[i].clear();
                teleop_ms[i].clear();
                connect_ms[i].clear();
            }
        }
    }
    println!("\n| server | REST keypoints p50 / p99 ms | teleop command p50 / p99 ms | new connection + keypoints p50 ms |");
    println!("|---|---|---|---|");
    let base = (
        percentile(&mut rest_ms[0], 0.5),
        percentile(&mut teleop_ms[0], 0.5),
        percentile(&mut connect_ms[0], 0.5),
    );
    for (i, v) in variants.iter().enumerate() {
        let (r50, r99) = (
            percentile(&mut rest_ms[i], 0.5),
            percentile(&mut rest_ms[i], 0.99),
        );
        let (t50, t99) = (
            percentile(&mut teleop_ms[i], 0.5),
            percentile(&mut teleop_ms[i], 0.99),
        );
        let c50 = percentile(&mut connect_ms[i], 0.5);
        println!(
            "| {} | {r50:.3} / {r99:.3} (×{:.2}) | {t50:.3} / {t99:.3} (×{:.2}) | {c50:.3} (×{:.2}) |",
            v.name,
            r50 / base.0,
            t50 / base.1,
            c50 / base.2
        );
    }
    println!(
        "({} requests, {} commands, {} new connections per server)",
        rest_ms[0].len(),
        teleop_ms[0].len(),
        connect_ms[0].len()
    );
    drop(streams);
    tokio::time::sleep(Duration::from_millis(10)).await;
}
