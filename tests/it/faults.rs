//! Faults, end to end over real sockets: a teleop client whose connection dies while a
//! frame is uploading or being perceived, an inference batch that fails, and (in
//! `faults_sigterm.rs`) SIGTERM under load on the real binary. Each must leave nothing
//! stuck: the robot free for the next controller, the session gauge back at 0, the
//! batcher serving the next request.

use std::time::{Duration, Instant};

use bytes::{Bytes, BytesMut};
use posebridge::api::grpc::pb;
use prost::Message;
use tonic::Code;

use crate::common;
use crate::h2raw::{self, grpc_frame};
use crate::teleop_support::*;

/// A teleop stream over a raw HTTP/2 connection that the test can cut at any byte.
struct RawStream {
    send: h2::SendStream<Bytes>,
    replies: h2::RecvStream,
    buffered: BytesMut,
    connection: tokio::task::JoinHandle<()>,
}

impl RawStream {
    /// Opens `/posebridge.v1.Teleop/Stream` and sends `first`. `reset`: the socket is
    /// closed with an RST (SO_LINGER 0) when cut, as a crashed host or a pulled cable
    /// on a NAT looks, rather than a FIN.
    async fn open(server: &common::FullServer, first: pb::TeleopRequest, reset: bool) -> Self {
        let (mut client, connection) = h2raw::connect(server.teleop, reset).await;
        let path = "/posebridge.v1.Teleop/Stream";
        let (response, mut send) = h2raw::call(&mut client, server.teleop, path).await;
        send.send_data(grpc_frame(&first.encode_to_vec()), false)
            .unwrap();
        let response = tokio::time::timeout(Duration::from_secs(10), response)
            .await
            .unwrap()
            .unwrap();
        assert_eq!(response.status(), 200);
        Self {
            send,
            replies: response.into_body(),
            buffered: BytesMut::new(),
            connection,
        }
    }

    /// The next reply message.
    async fn next(&mut self) -> pb::TeleopReply {
        loop {
            if self.buffered.len() >= 5 {
                let len = u32::from_be_bytes(self.buffered[1..5].try_into().unwrap()) as usize;
                if self.buffered.len() >= 5 + len {
                    let frame = self.buffered.split_to(5 + len);
                    return pb::TeleopReply::decode(&frame[5..]).unwrap();
                }
            }
            let data = tokio::time::timeout(Duration::from_secs(10), self.replies.data())
                .await
                .expect("a reply within 10 s")
                .expect("the stream is open")
                .unwrap();
            let _ = self.replies.flow_control().release_capacity(data.len());
            self.buffered.extend_from_slice(&data);
        }
    }

    /// The next reply that is a command made from an input.
    async fn command(&mut self) -> pb::JointCommand {
        loop {
            if let Some(pb::teleop_reply::Msg::Command(c)) = self.next().await.msg {
                if c.capture_time_us != 0 {
                    return c;
                }
            }
        }
    }

    fn send(&mut self, m: &pb::TeleopRequest) {
        self.send
            .send_data(grpc_frame(&m.encode_to_vec()), false)
            .unwrap();
    }

    /// Sends the first `part` bytes of `m`'s frame: the server has the length prefix and
    /// part of the message, and waits for the rest.
    async fn send_part(&mut self, m: &pb::TeleopRequest, part: usize) {
        let frame = grpc_frame(&m.encode_to_vec());
        assert!(part < frame.len());
        self.send.reserve_capacity(part);
        // Give the flow-control window a moment to let the part out onto the socket.
        self.send.send_data(frame.slice(..part), false).unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    /// Drops the TCP connection (the h2 connection task owns the socket).
    async fn cut(self) {
        self.connection.abort();
        let _ = self.connection.await;
        drop(self.send);
        drop(self.replies);
    }
}

/// Waits until `f` holds, or fails naming `what` after 10 s.
async fn eventually(what: &str, mut f: impl FnMut() -> bool) {
    let t = Instant::now();
    while !f() {
        assert!(t.elapsed() < Duration::from_secs(10), "{what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// A new controller claims the robot (retrying while the old session winds down); its
/// `SessionStarted`.
async fn claim(server: &common::FullServer, robot: &str) -> (Stream, pb::SessionStarted) {
    let t = Instant::now();
    loop {
        match open(server, patient(config(robot))).await {
            Ok(mut s) => {
                let Some(pb::teleop_reply::Msg::Started(st)) =
                    tokio::time::timeout(Duration::from_secs(10), s.rx.message())
                        .await
                        .unwrap()
                        .unwrap()
                        .unwrap()
                        .msg
                else {
                    panic!("SessionStarted first")
                };
                return (s, st);
            }
            Err(e) if e.code() == Code::AlreadyExists && t.elapsed() < Duration::from_secs(5) => {
                tokio::time::sleep(Duration::from_millis(20)).await
            }
            Err(e) => panic!("the robot is still claimed: {e:?}"),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_cut_while_a_frame_uploads_frees_the_robot_and_keeps_its_latch() {
    let server = common::serve_all(common::test_config(), true).await;
    let gauge = || server.metrics.teleop_sessions.get();
    let mut s = RawStream::open(&server, patient(config("ur5e")), true).await;
    s.send(&keypoints(-0.25, 1));
    s.command().await;
    assert_eq!(gauge(), 1);
    // The operator's pedal, then a 2 MB frame whose upload the connection dies in.
    s.send(&pb::TeleopRequest {
        msg: Some(pb::teleop_request::Msg::Estop(pb::EStop {
            reason: "pedal".into(),
        })),
    });
    let big = frame(vec![0xAB; 2 << 20], 2);
    s.send_part(&big, 300_000).await;
    s.cut().await;
    eventually("the session ended after the cut", || gauge() == 0).await;
    // The robot is free for the next controller, and the stop survived: latched until a
    // resume with a fresh measured state (the latch outlives any one session by design).
    let (mut next, st) = claim(&server, "ur5e").await;
    assert!(st.estopped, "the e-stop survives the dead connection");
    next.send(keypoints(-0.1, 3)).await;
    let (c, _) = next.command().await;
    assert!(has(&c, "estop") && has(&c, "held"), "{:?}", c.status);
    drop(next);
    eventually("the second session ended", || gauge() == 0).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_cut_while_its_frame_is_perceived_frees_the_robot() {
    let server = common::serve_all(common::test_config(), true).await;
    let gauge = || server.metrics.teleop_sessions.get();
    let jpeg = common::fixture("astronaut.jpg");
    let mut s = RawStream::open(&server, patient(config("so101")), false).await;
    s.send(&frame(jpeg.clone(), 1));
    s.command().await;
    // A whole frame, then the connection closes while the detector and landmarks run
    // on it (hundreds of milliseconds in a debug build).
    s.send(&frame(jpeg.clone(), 2));
    tokio::time::sleep(Duration::from_millis(20)).await;
    s.cut().await;
    eventually("the session ended after the cut", || gauge() == 0).await;
    // The robot is not latched: a client leaving is no stop (the next session engages
    // from its measured state).
    let (mut next, st) = claim(&server, "so101").await;
    assert!(!st.estopped);
    next.send(frame(jpeg, 3)).await;
    let (c, _) = next.command().await;
    assert_eq!(c.capture_time_us, 3);
    assert!(!has(&c, "estop"), "{:?}", c.status);
    drop(next);
    eventually("the second session ended", || gauge() == 0).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failed_inference_batch_gets_503_and_the_batcher_serves_the_next_request() {
    let mut c = common::test_config();
    // Room for the concurrent frames to share a detector batch.
    c.batching.max_batch = 4;
    c.batching.max_queue_delay_ms = 40;
    let server = common::serve_all(c, true).await;
    let hook = server
        .engine
        .faults(posebridge::engine::POSE_DETECTOR)
        .unwrap()
        .clone();
    let client = reqwest::Client::new();
    let url = format!("http://{}/v1/frames", server.http);
    let jpeg = common::fixture("astronaut.jpg");
    let post = || {
        client
            .post(&url)
            .header("content-type", "image/jpeg")
            .body(jpeg.clone())
            .send()
    };
    hook.fail_next(1);
    let answers = futures::future::join_all((0..3).map(|_| post())).await;
    let mut failed = 0;
    for r in answers {
        let r = r.unwrap();
        let status = r.status();
        let retry = r.headers().get("retry-after").cloned();
        let body: serde_json::Value = r.json().await.unwrap();
        match status.as_u16() {
            200 => assert!(body["people"].is_array(), "{body}"),
            503 => {
                failed += 1;
                assert_eq!(body["kind"], "inference_failed", "{body}");
                let error = body["error"].as_str().unwrap();
                assert!(error.contains("pose_detection"), "{error}");
                assert_eq!(retry.unwrap(), "1");
            }
            s => panic!("{s}: {body}"),
        }
    }
    assert!(failed >= 1, "the failed batch's requests were answered 503");
    assert_eq!(hook.armed(), 0, "exactly the armed batch failed");
    // The batcher goes on: the next requests are served.
    for _ in 0..2 {
        let r = post().await.unwrap();
        assert_eq!(r.status(), 200);
    }
    let text = common::metrics_at(server.http).await;
    let line = "posebridge_rejections_total{reason=\"inference_error\"}";
    assert_eq!(common::metric_value(&text, line), Some(1.0), "{line}");

    // The same over gRPC: UNAVAILABLE (retryable) with the kind, never INTERNAL.
    hook.fail_next(1);
    let mut grpc = pb::inference_client::InferenceClient::connect(server.grpc_url())
        .await
        .unwrap();
    let request = || pb::AnalyzeFrameRequest {
        image: Some(pb::Image {
            data: Some(pb::image::Data::Encoded(jpeg.clone())),
        }),
        ..Default::default()
    };
    let e = grpc.analyze_frame(request()).await.unwrap_err();
    assert_eq!(e.code(), Code::Unavailable, "{e:?}");
    let kind = e
        .metadata()
        .get("posebridge-kind")
        .unwrap()
        .to_str()
        .unwrap();
    assert_eq!(kind, "inference_failed");
    grpc.analyze_frame(request()).await.unwrap();
}
