//! Hostile-slow clients on the real REST listener: headers, bodies and idle keep-alive
//! connections are timed out, and while 16 slow uploaders keep reconnecting, legitimate
//! clients keep getting answers (the issue-15 lock-out).

use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use crate::common;

fn config() -> posebridge::config::Config {
    let mut c = common::test_config();
    c.server.header_read_timeout_ms = 1_000;
    c.server.body_grace_ms = 1_000;
    c.server.body_min_bytes_per_s = 4_096;
    c
}

/// Reads until the peer closes (or `limit` passes); the bytes and whether it closed.
async fn read_until_closed(s: &mut TcpStream, limit: Duration) -> (Vec<u8>, bool) {
    let mut out = Vec::new();
    let mut buf = [0u8; 4096];
    let deadline = Instant::now() + limit;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match tokio::time::timeout(left, s.read(&mut buf)).await {
            Err(_) => return (out, false),
            Ok(Ok(0)) | Ok(Err(_)) => return (out, true),
            Ok(Ok(n)) => out.extend_from_slice(&buf[..n]),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_headers_slow_bodies_and_idle_connections_are_closed() {
    let server = common::serve_all(config(), true).await;
    // Headers trickled one byte per 300 ms: closed by the header timeout (1 s).
    let mut s = TcpStream::connect(server.http).await.unwrap();
    let started = Instant::now();
    for b in b"GET /healthz HTTP/1.1\r\nHost: x\r\n".iter().take(8) {
        if s.write_all(&[*b]).await.is_err() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    let (_, closed) = read_until_closed(&mut s, Duration::from_secs(5)).await;
    assert!(closed, "slow headers not cut");
    assert!(started.elapsed() < Duration::from_secs(5));

    // An idle keep-alive connection is closed after the same timeout.
    let mut s = TcpStream::connect(server.http).await.unwrap();
    s.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    let mut buf = [0u8; 1024];
    let n = s.read(&mut buf).await.unwrap();
    assert!(
        buf[..n].starts_with(b"HTTP/1.1 200"),
        "{:?}",
        String::from_utf8_lossy(&buf[..n])
    );
    let idle = Instant::now();
    let (_, closed) = read_until_closed(&mut s, Duration::from_secs(5)).await;
    assert!(closed, "idle keep-alive not closed");
    assert!(
        idle.elapsed() >= Duration::from_millis(900),
        "{:?}",
        idle.elapsed()
    );

    // A body at one byte per 200 ms: answered with an error and closed soon after the
    // grace, not held for the body's 100 kB.
    let mut s = TcpStream::connect(server.http).await.unwrap();
    s.write_all(
        b"POST /v1/frames HTTP/1.1\r\nHost: x\r\nContent-Type: image/jpeg\r\nContent-Length: 100000\r\n\r\n",
    )
    .await
    .unwrap();
    let started = Instant::now();
    let trickle = async {
        loop {
            if s.write_all(b"x").await.is_err() {
                return;
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
            if started.elapsed() > Duration::from_secs(8) {
                return;
            }
        }
    };
    trickle.await;
    assert!(
        started.elapsed() < Duration::from_secs(5),
        "slow body not cut: {:?}",
        started.elapsed()
    );
    let (answer, _) = read_until_closed(&mut s, Duration::from_secs(2)).await;
    let answer = String::from_utf8_lossy(&answer);
    assert!(answer.contains("too slow"), "{answer}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn legitimate_clients_keep_succeeding_while_16_slow_uploaders_run() {
    let server = common::serve_all(config(), true).await;
    let addr = server.http;
    let stop = tokio_util::sync::CancellationToken::new();
    let mut attackers = Vec::new();
    for _ in 0..16 {
        let stop = stop.clone();
        attackers.push(tokio::spawn(async move {
            let mut connections = 0u32;
            // Reconnect whenever cut, as a hostile client would.
            while !stop.is_cancelled() {
                let Ok(mut s) = TcpStream::connect(addr).await else {
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                };
                connections += 1;
                let head = b"POST /v1/frames HTTP/1.1\r\nHost: x\r\nContent-Type: image/jpeg\r\nContent-Length: 1000000\r\n\r\n";
                if s.write_all(head).await.is_err() {
                    continue;
                }
                loop {
                    tokio::select! {
                        _ = stop.cancelled() => return connections,
                        _ = tokio::time::sleep(Duration::from_millis(250)) => {}
                    }
                    if s.write_all(b"x").await.is_err() {
                        break;
                    }
                }
            }
            connections
        }));
    }
    // Let them take hold.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let client = reqwest::Client::new();
    let jpeg = common::fixture("astronaut.jpg");
    let (mut ok, mut total) = (0, 0);
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(8) {
        let r = common::post_frame(
            &client,
            &common::Server {
                addr,
                engine: server.engine.clone(),
                metrics: server.metrics.clone(),
            },
            "image/jpeg",
            jpeg.clone(),
        )
        .await;
        total += 1;
        if r.status() == 200 {
            ok += 1;
        } else {
            eprintln!("legitimate request: {}", r.status());
        }
    }
    stop.cancel();
    let mut reconnects = 0;
    for a in attackers {
        reconnects += a.await.unwrap();
    }
    eprintln!("legitimate: {ok}/{total} OK; attackers opened {reconnects} connections");
    assert!(total >= 5, "{total}");
    // Every legitimate request succeeds: the attackers' bodies never reach admission.
    assert_eq!(ok, total, "{ok}/{total}");
    // And the attackers were cut and had to reconnect.
    assert!(reconnects > 16, "{reconnects}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_client_address_is_held_to_its_share() {
    let mut c = config();
    c.server.max_requests_per_client = 2;
    c.server.max_connections_per_client = 4;
    c.server.body_grace_ms = 5_000;
    let server = common::serve_all(c, true).await;
    // Two uploads in progress from 127.0.0.1 take its two request slots.
    let mut holders = Vec::new();
    for _ in 0..2 {
        let mut s = TcpStream::connect(server.http).await.unwrap();
        s.write_all(b"POST /v1/frames HTTP/1.1\r\nHost: x\r\nContent-Type: image/jpeg\r\nContent-Length: 1000\r\n\r\nxx")
            .await
            .unwrap();
        holders.push(s);
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    let r = reqwest::Client::new()
        .get(format!("http://{}/v1/robots", server.http))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 429);
    assert_eq!(r.headers()["retry-after"], "1");
    let body: serde_json::Value = r.json().await.unwrap();
    assert_eq!(body["kind"], "concurrency_limited", "{body}");
    assert!(
        body["error"].as_str().unwrap().contains("127.0.0.1"),
        "{body}"
    );
    // Probes are never refused.
    let r = reqwest::get(format!("http://{}/healthz", server.http))
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    // Connections beyond four from one address are closed at once.
    let mut extra = Vec::new();
    for _ in 0..2 {
        extra.push(TcpStream::connect(server.http).await.unwrap());
    }
    let mut fifth = TcpStream::connect(server.http).await.unwrap();
    let (_, closed) = read_until_closed(&mut fifth, Duration::from_secs(2)).await;
    assert!(closed, "a fifth connection is refused");
    // Slots come back when the holders leave.
    drop(holders);
    drop(extra);
    tokio::time::sleep(Duration::from_millis(200)).await;
    let r = reqwest::get(format!("http://{}/v1/robots", server.http))
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_server_holds_at_most_max_connections() {
    let mut c = config();
    c.server.max_connections = 3;
    let server = common::serve_all(c, false).await;
    // Three idle connections, one per listener and one more on REST: the server is full.
    let mut held = vec![
        TcpStream::connect(server.http).await.unwrap(),
        TcpStream::connect(server.grpc).await.unwrap(),
        TcpStream::connect(server.teleop).await.unwrap(),
    ];
    tokio::time::sleep(Duration::from_millis(100)).await;
    let mut fourth = TcpStream::connect(server.http).await.unwrap();
    let (_, closed) = read_until_closed(&mut fourth, Duration::from_secs(2)).await;
    assert!(closed, "a fourth connection is refused");
    // One leaves; a new one is served.
    held.pop();
    tokio::time::sleep(Duration::from_millis(100)).await;
    let mut s = TcpStream::connect(server.http).await.unwrap();
    s.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    let mut buf = [0u8; 64];
    let n = s.read(&mut buf).await.unwrap();
    assert!(
        buf[..n].starts_with(b"HTTP/1.1 200"),
        "{:?}",
        String::from_utf8_lossy(&buf[..n])
    );
}
