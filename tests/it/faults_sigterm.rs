//! SIGTERM under load, on the real binary: REST clients posting frames and teleop
//! streams sending input when the signal comes. In-flight requests finish, later ones
//! get a clean refusal (a 503 JSON body, or a connection the server no longer accepts),
//! never a hang; every teleop stream gets its final HOLD and the Shutdown event and ends
//! cleanly; the process exits 0 within the drain period.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use posebridge::api::grpc::pb;
use tokio_stream::wrappers::ReceiverStream;

use crate::process::Process;
use crate::teleop_support::*;

/// One REST request: when it was sent and answered, and how.
#[derive(Debug)]
struct Outcome {
    sent: Instant,
    answered: Instant,
    /// The HTTP status and the error body's kind, or the transport error.
    result: Result<(u16, String), String>,
}

/// What a teleop stream saw after the signal.
#[derive(Debug, Default)]
struct StreamEnd {
    shutdown_event: bool,
    /// Whether the last command was a HOLD (or at rest).
    last_held: bool,
    /// How the stream ended: `Ok` for a clean end of stream.
    end: Option<Result<(), String>>,
}

async fn rest_client(url: String, stop: Instant, out: Arc<Mutex<Vec<Outcome>>>) {
    let client = reqwest::Client::builder()
        .timeout(Duration::from_secs(20))
        .build()
        .unwrap();
    let jpeg = crate::common::fixture("astronaut.jpg");
    while Instant::now() < stop {
        let sent = Instant::now();
        let r = client
            .post(&url)
            .header("content-type", "image/jpeg")
            .body(jpeg.clone())
            .send()
            .await;
        let result = match r {
            Ok(r) => {
                let status = r.status().as_u16();
                let body: serde_json::Value = r.json().await.unwrap_or_default();
                Ok((status, body["kind"].as_str().unwrap_or("").to_string()))
            }
            Err(e) => Err(format!("{e:?}")),
        };
        let refused = result.is_err();
        out.lock().unwrap().push(Outcome {
            sent,
            answered: Instant::now(),
            result,
        });
        if refused {
            // The server is going away: try again a little later, as a client would.
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }
}

async fn teleop_stream(url: String, robot_id: String) -> StreamEnd {
    let mut client = pb::teleop_client::TeleopClient::connect(url).await.unwrap();
    let (tx, rx) = tokio::sync::mpsc::channel(16);
    let mut first = patient(config("ur5e"));
    if let Some(pb::teleop_request::Msg::Config(c)) = &mut first.msg {
        c.robot_id = robot_id;
    }
    tx.send(first).await.unwrap();
    let mut replies = client
        .stream(ReceiverStream::new(rx))
        .await
        .unwrap()
        .into_inner();
    // Input every 30 ms until the stream ends.
    let feeder = tokio::spawn(async move {
        for i in 1u64.. {
            let wrist = -0.25 + 0.002 * (i % 50) as f32;
            if tx.send(keypoints(wrist, i * 1000)).await.is_err() {
                return;
            }
            tokio::time::sleep(Duration::from_millis(30)).await;
        }
    });
    let mut end = StreamEnd::default();
    let shutdown = pb::session_event::Kind::Shutdown as i32;
    loop {
        match tokio::time::timeout(Duration::from_secs(30), replies.message()).await {
            Err(_) => {
                end.end = Some(Err("no reply or end within 30 s".into()));
                break;
            }
            Ok(Ok(Some(r))) => match r.msg {
                Some(pb::teleop_reply::Msg::Event(e)) if e.kind == shutdown => {
                    end.shutdown_event = true
                }
                Some(pb::teleop_reply::Msg::Command(c)) => {
                    end.last_held = has(&c, "held") || c.velocities.iter().all(|v| *v == 0.0)
                }
                _ => {}
            },
            Ok(Ok(None)) => {
                end.end = Some(Ok(()));
                break;
            }
            Ok(Err(status)) => {
                end.end = Some(Err(format!("{status:?}")));
                break;
            }
        }
    }
    feeder.abort();
    end
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_under_load_drains_rest_ends_teleop_with_a_hold_and_exits_0() {
    let mut server = Process::start(&[]);
    let url = format!("http://{}/v1/frames", server.http);
    let teleop_url = format!("http://{}", server.teleop);
    let streams: Vec<_> = (0..2)
        .map(|k| tokio::spawn(teleop_stream(teleop_url.clone(), format!("ur5e-{k}"))))
        .collect();
    let outcomes = Arc::new(Mutex::new(Vec::new()));
    let stop = Instant::now() + Duration::from_secs(12);
    let clients: Vec<_> = (0..4)
        .map(|_| tokio::spawn(rest_client(url.clone(), stop, outcomes.clone())))
        .collect();
    // Load for a while, then the signal.
    tokio::time::sleep(Duration::from_secs(3)).await;
    let term = Instant::now();
    server.terminate();
    let (code, took) = tokio::task::spawn_blocking(move || {
        let r = server.wait_exit(Duration::from_secs(15));
        drop(server);
        r
    })
    .await
    .unwrap();
    assert!(code.success(), "exit after SIGTERM under load: {code:?}");
    // The drain: request_timeout_ms × 2 for REST (4 s by default), plus a step.
    assert!(took < Duration::from_secs(6), "exit took {took:?}");
    for c in clients {
        c.await.unwrap();
    }
    for (k, s) in streams.into_iter().enumerate() {
        let end = s.await.unwrap();
        assert!(end.shutdown_event, "stream {k}: no Shutdown event: {end:?}");
        assert!(
            end.last_held,
            "stream {k}: the last command is no HOLD: {end:?}"
        );
        assert_eq!(end.end, Some(Ok(())), "stream {k} did not end cleanly");
    }
    let outcomes = outcomes.lock().unwrap();
    let before: Vec<_> = outcomes
        .iter()
        .filter(|o| o.sent + Duration::from_millis(100) < term)
        .collect();
    let in_flight = before.iter().filter(|o| o.answered > term).count();
    eprintln!(
        "{} requests, {} sent before SIGTERM, {in_flight} in flight at it; exit {took:?}; {:?}",
        outcomes.len(),
        before.len(),
        before.iter().map(|o| &o.result).collect::<Vec<_>>()
    );
    assert!(before.len() >= 4, "the load ran: {}", before.len());
    // Sent well before the signal: answered, including those still in flight at it — 200,
    // or a 503 with its kind when the loaded machine made one miss its deadline (a clean
    // refusal, as without a signal); never a dropped connection.
    for o in &before {
        match &o.result {
            Ok((200, _)) => {}
            Ok((503, kind)) => assert!(!kind.is_empty(), "a 503 without a kind"),
            other => panic!("a request sent before SIGTERM: {other:?}"),
        }
    }
    assert!(in_flight >= 1, "some request was in flight at SIGTERM");
    let finished = before
        .iter()
        .filter(|o| o.answered > term && matches!(o.result, Ok((200, _))))
        .count();
    assert!(
        finished >= 1,
        "an in-flight request finished with 200 after the signal"
    );
    // After it: answered (200, or 503 with a kind) or refused at the connection; never a
    // hang (the client's 20 s timeout) and never a 500.
    for o in outcomes
        .iter()
        .filter(|o| o.sent + Duration::from_millis(100) >= term)
    {
        match &o.result {
            Ok((200, _)) => {}
            Ok((503, kind)) => assert!(!kind.is_empty(), "a 503 without a kind"),
            Ok((status, kind)) => panic!("after SIGTERM: {status} {kind}"),
            Err(e) => assert!(
                !e.contains("TimedOut") && !e.contains("timed out"),
                "a request hung: {e}"
            ),
        }
    }
}
