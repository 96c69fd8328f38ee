//! Hostile-slow clients on the gRPC ports: a unary message trickled byte by byte is cut
//! at the body rate and frees the request slots it held; a connection with nothing in
//! progress is closed after `server.idle_timeout_ms` (an open teleop stream is not); a
//! peer that stops answering HTTP/2 PINGs is dropped.

use std::time::{Duration, Instant};

use posebridge::api::grpc::pb;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tonic::Code;

use crate::common;
use crate::h2raw;
use crate::teleop_support::*;

fn config() -> posebridge::config::Config {
    let mut c = common::test_config();
    c.server.body_grace_ms = 1_000;
    c.server.body_min_bytes_per_s = 4_096;
    c
}

fn analyze_request() -> pb::AnalyzeFrameRequest {
    pb::AnalyzeFrameRequest {
        image: Some(pb::Image {
            data: Some(pb::image::Data::Encoded(common::fixture("astronaut.jpg"))),
        }),
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn trickled_unary_messages_are_cut_and_free_the_slots_they_held() {
    let mut c = config();
    c.server.max_requests_per_client = 4;
    let server = common::serve_all(c, true).await;
    // Four calls from 127.0.0.1 declare 100 kB messages and send a byte every 200 ms:
    // they hold the address's four request slots while they upload.
    let (mut client, _connection) = h2raw::connect(server.grpc, false).await;
    let mut slow = Vec::new();
    for _ in 0..4 {
        let path = "/posebridge.v1.Inference/AnalyzeFrame";
        let (response, mut send) = h2raw::call(&mut client, server.grpc, path).await;
        send.send_data(bytes::Bytes::from_static(&[0, 0, 1, 0x86, 0xA0]), false)
            .unwrap();
        let trickle = tokio::spawn(async move {
            for _ in 0..100 {
                tokio::time::sleep(Duration::from_millis(200)).await;
                if send
                    .send_data(bytes::Bytes::from_static(b"x"), false)
                    .is_err()
                {
                    return;
                }
            }
        });
        slow.push((response, trickle));
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut grpc = pb::inference_client::InferenceClient::connect(server.grpc_url())
        .await
        .unwrap();
    let e = grpc.analyze_frame(analyze_request()).await.unwrap_err();
    assert_eq!(
        e.code(),
        Code::ResourceExhausted,
        "the slots are held: {e:?}"
    );
    // Past the grace (1 s) at far under 4 kB/s: each is cut with DEADLINE_EXCEEDED and
    // kind body_too_slow, well before its 100 kB could have trickled in (8 minutes).
    let started = Instant::now();
    for (response, trickle) in slow {
        let (code, kind) = tokio::time::timeout(Duration::from_secs(5), h2raw::status(response))
            .await
            .expect("the trickled call is answered");
        assert_eq!(code, (Code::DeadlineExceeded as i32).to_string());
        assert_eq!(kind, "body_too_slow");
        trickle.abort();
    }
    assert!(
        started.elapsed() < Duration::from_secs(3),
        "{:?}",
        started.elapsed()
    );
    // The slots are free again.
    let r = grpc.analyze_frame(analyze_request()).await.unwrap();
    assert!(!r.into_inner().people.is_empty());
    let text = common::metrics_at(server.http).await;
    let line = "posebridge_grpc_requests_total{code=\"deadline_exceeded\",method=\"AnalyzeFrame\"}";
    assert_eq!(common::metric_value(&text, line), Some(4.0), "{line}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_grpc_connections_are_closed_but_open_streams_are_not() {
    let mut c = config();
    c.server.idle_timeout_ms = 500;
    let server = common::serve_all(c, true).await;
    // A connection that completes the HTTP/2 handshake (and answers PINGs) but never
    // makes a call: closed after the idle timeout.
    for addr in [server.grpc, server.teleop, server.http] {
        let (_client, connection) = h2raw::connect(addr, false).await;
        let started = Instant::now();
        tokio::time::timeout(Duration::from_secs(5), connection)
            .await
            .expect("the idle connection is closed")
            .unwrap();
        let idle = started.elapsed();
        assert!(
            idle >= Duration::from_millis(400) && idle < Duration::from_secs(3),
            "{addr}: closed after {idle:?}"
        );
    }
    // A unary call resets the clock: the connection stays while it is in use.
    let mut grpc = pb::inference_client::InferenceClient::connect(server.grpc_url())
        .await
        .unwrap();
    for _ in 0..3 {
        grpc.list_models(pb::ListModelsRequest {}).await.unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    // A teleop stream with no input for four idle periods is a call in progress: its
    // commands keep coming (the session's own idle rules are the teleop config's).
    let mut s = started_patient(&server, "ur5e").await;
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(2) {
        s.any_command().await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_peer_that_stops_answering_pings_is_dropped() {
    let mut c = config();
    c.server.http2_keepalive_interval_ms = 300;
    c.server.http2_keepalive_timeout_ms = 300;
    let server = common::serve_all(c, true).await;
    for addr in [server.grpc, server.teleop, server.http] {
        // The client preface and an empty SETTINGS, then silence: no SETTINGS ack, no
        // PING ack, as a frozen peer.
        let mut s = TcpStream::connect(addr).await.unwrap();
        s.write_all(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n\x00\x00\x00\x04\x00\x00\x00\x00\x00")
            .await
            .unwrap();
        let started = Instant::now();
        let mut buf = [0u8; 1024];
        let closed = tokio::time::timeout(Duration::from_secs(5), async {
            loop {
                match s.read(&mut buf).await {
                    Ok(0) | Err(_) => return,
                    Ok(_) => {}
                }
            }
        })
        .await;
        assert!(closed.is_ok(), "{addr}: a peer silent to PINGs is kept");
        assert!(
            started.elapsed() < Duration::from_secs(3),
            "{addr}: {:?}",
            started.elapsed()
        );
    }
}
