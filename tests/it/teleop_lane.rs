//! The latency-first teleop lane over real sockets: while at most
//! `runtime.teleop_lane_streams` streams are open their frames run on the lane's own pose
//! sessions (`pose_landmark_full/teleop`), REST frames on the pool; beyond it streams go
//! back to the pool, and return to the lane when streams close; `teleop_threads = 0` has
//! no lane. Which sessions ran is read from the batchers' run counts (`posebridge_batch_size`).

use crate::common;
use crate::teleop_support::*;

use std::time::{Duration, Instant};

use pb::teleop_request::Msg;
use posebridge::api::grpc::pb;
use posebridge::engine::{LANE_SUFFIX, POSE_LANDMARKS};

/// Landmark-model runs of the lane and of the pool so far (the batchers' run counts).
fn runs(server: &common::FullServer) -> (f64, f64) {
    let count = |model: &str| {
        server
            .metrics
            .batch_size
            .with_label_values(&[model])
            .get_sample_count() as f64
    };
    (
        count(&format!("{POSE_LANDMARKS}{LANE_SUFFIX}")),
        count(POSE_LANDMARKS),
    )
}

/// A stream for its own robot (`so101-k`).
async fn stream(server: &common::FullServer, k: usize) -> Stream {
    let mut c = patient(config("so101"));
    if let Some(Msg::Config(c)) = &mut c.msg {
        c.robot_id = format!("so101-{k}");
    }
    let mut s = open(server, c).await.unwrap();
    s.next().await;
    s
}

/// Sends `n` frames on `s`, one command back for each; returns the landmark runs each
/// side made meanwhile (lane, pool).
async fn frames(server: &common::FullServer, s: &mut Stream, n: u64, t0: u64) -> (f64, f64) {
    let jpeg = common::fixture("astronaut.jpg");
    let before = runs(server);
    for i in 1..=n {
        s.send(frame(jpeg.clone(), t0 + i * 33_000)).await;
        s.command().await;
    }
    let after = runs(server);
    (after.0 - before.0, after.1 - before.1)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_runs_on_the_lane_and_rest_frames_on_the_pool() {
    let server = common::serve_all(common::test_config(), true).await;
    let mut s = stream(&server, 0).await;
    assert_eq!(server.engine.open_streams(), 1);
    assert_eq!(
        frames(&server, &mut s, 4, 0).await,
        (4.0, 0.0),
        "lane, pool"
    );
    let before = runs(&server);
    let client = reqwest::Client::new();
    let r = client
        .post(format!("http://{}/v1/frames", server.http))
        .header("content-type", "image/jpeg")
        .body(common::fixture("astronaut.jpg"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let after = runs(&server);
    assert_eq!(
        (after.0 - before.0, after.1 - before.1),
        (0.0, 1.0),
        "a REST frame runs on the pool"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn beyond_the_lane_streams_run_on_the_pool_and_return_when_one_closes() {
    let mut config = common::test_config();
    config.runtime.teleop_lane_streams = 1;
    let server = common::serve_all(config, true).await;
    let mut first = stream(&server, 0).await;
    assert_eq!(frames(&server, &mut first, 2, 0).await, (2.0, 0.0));
    let second = stream(&server, 1).await;
    assert_eq!(server.engine.open_streams(), 2);
    assert_eq!(
        frames(&server, &mut first, 3, 100_000).await,
        (0.0, 3.0),
        "two streams open, one fits the lane: both on the pool"
    );
    drop(second);
    let t = Instant::now();
    while server.engine.open_streams() > 1 && t.elapsed() < Duration::from_secs(5) {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(
        server.engine.open_streams(),
        1,
        "the closed stream's slot is freed"
    );
    assert_eq!(frames(&server, &mut first, 2, 300_000).await, (2.0, 0.0));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_lane_with_zero_teleop_threads() {
    let mut config = common::test_config();
    config.runtime.teleop_threads = 0;
    let server = common::serve_all(config, true).await;
    let mut s = stream(&server, 0).await;
    assert_eq!(frames(&server, &mut s, 3, 0).await, (0.0, 3.0));
}
