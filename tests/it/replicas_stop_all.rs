//! StopAll across replicas (issue 19): robots are sharded over the replicas, so one StopAll,
//! whichever replica the router gives it to, must latch every robot of every replica; the
//! caller's key is checked again by each peer; a peer that cannot be stopped is named in an
//! UNAVAILABLE answer, never hidden. Two real replicas with keys behind the real nginx
//! (tests/it/replicas.rs' harness, the router's own stop_all.conf).

use std::time::Duration;

use posebridge::api::grpc::pb;
use posebridge::api::grpc::pb::inference_client::InferenceClient;
use posebridge::api::grpc::stop_all::{RpcStatus, DETAILS_TYPE_URL, UNREACHED_HEADER};
use posebridge::auth::keys::{append, new_key};
use posebridge::auth::Scope;
use prost::Message as _;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;

use crate::auth::{with_token, TempDir};
use crate::replicas::{config_for, meta, pair, robot_of, Nginx};
use crate::teleop_support::{keypoints, Stream};

/// A controller's stream for `robot_id` through the router, with `token`.
async fn controller(router: &str, robot_id: &str, token: &str) -> Stream {
    let mut client = pb::teleop_client::TeleopClient::connect(router.to_string())
        .await
        .unwrap();
    let (tx, rx) = mpsc::channel(64);
    tx.send(config_for(robot_id)).await.unwrap();
    let mut request = with_token(ReceiverStream::new(rx), Some(token));
    request
        .metadata_mut()
        .insert(posebridge::api::ROBOT_ID_HEADER, robot_id.parse().unwrap());
    let response = client.stream(request).await.unwrap();
    let mut s = Stream {
        tx,
        rx: response.into_inner(),
    };
    match s.next().await {
        pb::teleop_reply::Msg::Started(_) => {}
        other => panic!("{robot_id}: expected SessionStarted, got {other:?}"),
    }
    s.send(keypoints(-0.1, 1)).await;
    s.command().await;
    s
}

async fn stop_all(url: String, token: &str) -> Result<pb::StopAllResponse, tonic::Status> {
    let mut c = InferenceClient::connect(url).await.unwrap();
    let call = c.stop_all(with_token(
        pb::StopAllRequest {
            reason: "cluster drill".into(),
        },
        Some(token),
    ));
    // Bounded: a down peer costs the fan-out its timeout, not a hang.
    tokio::time::timeout(Duration::from_secs(20), call)
        .await
        .expect("StopAll answers")
        .map(tonic::Response::into_inner)
}

/// The StopAllResponse in an UNAVAILABLE status' details (google.rpc.Status).
fn details(s: &tonic::Status) -> pb::StopAllResponse {
    let status = RpcStatus::decode(s.details()).expect("google.rpc.Status details");
    assert_eq!(status.code, Code::Unavailable as i32);
    let any = status.details.first().expect("one detail");
    assert_eq!(any.type_url, DETAILS_TYPE_URL);
    pb::StopAllResponse::decode(any.value.as_slice()).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_stop_all_latches_every_replica_s_robots_and_names_a_peer_it_cannot_reach() {
    // The same keys on both replicas, but `zero-only` exists on replica 0 alone.
    let dir = TempDir::new("stop-all");
    let files = [dir.0.join("keys-0.toml"), dir.0.join("keys-1.toml")];
    let mut token = std::collections::HashMap::new();
    for (id, scopes, on) in [
        ("rc", vec![Scope::Teleop(None)], &files[..]),
        ("safety", vec![Scope::Estop], &files[..]),
        ("zero-only", vec![Scope::Estop], &files[..1]),
    ] {
        let (record, t) = new_key(id, &scopes).unwrap();
        for f in on {
            append(f, &record).unwrap();
        }
        token.insert(id, t);
    }
    let replicas = pair(|ordinal, c| {
        c.auth.keys_file = Some(files[ordinal as usize].clone());
        c.cluster.peer_timeout_ms = 2_000;
    })
    .await;
    let nginx = Nginx::start(&[&replicas[0], &replicas[1]]);
    let router = format!("http://{}", nginx.grpc);
    let ids = [robot_of(0), robot_of(1)];
    let mut streams = Vec::new();
    for id in &ids {
        streams.push(controller(&router, id, &token["rc"]).await);
    }

    // A key without `estop`: refused where it lands, nothing fanned out.
    let e = stop_all(router.clone(), &token["rc"]).await.unwrap_err();
    assert_eq!(e.code(), Code::PermissionDenied, "{e:?}");

    // One StopAll through the router: both replicas' robots latched, each listed.
    let r = stop_all(router.clone(), &token["safety"])
        .await
        .unwrap_or_else(|e| panic!("{e:?}\n{}", nginx.log()));
    let mut want = ids.to_vec();
    want.sort();
    assert_eq!(r.robot_ids, want);
    assert_eq!(r.replicas.len(), 2, "{r:?}");
    for (ordinal, rs) in (0u32..).zip(&r.replicas) {
        assert_eq!(rs.ordinal, ordinal);
        assert!(rs.stopped, "{rs:?}");
        assert_eq!(rs.robot_ids, [ids[ordinal as usize].clone()], "{rs:?}");
    }
    // Both controllers' streams see the latch, whichever replica took the call.
    for (s, id) in streams.iter_mut().zip(&ids) {
        let e = s.event(pb::session_event::Kind::Estop).await;
        assert_eq!(e.detail, "cluster drill", "{id}");
        let (c, _) = s.until("estop").await;
        assert!(crate::teleop_support::has(&c, "held"), "{id}");
    }

    // The credential travels with the fan-out and each peer checks it: a key replica 1
    // does not know stops replica 0 and names replica 1, UNAUTHENTICATED there.
    let e = stop_all(replicas[0].grpc_url(), &token["zero-only"])
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::Unavailable, "{e:?}");
    assert_eq!(meta(e.metadata(), UNREACHED_HEADER).as_deref(), Some("1"));
    let d = details(&e);
    assert!(d.replicas[0].stopped && !d.replicas[1].stopped, "{d:?}");
    assert!(d.replicas[1].error.contains("Unauthenticated"), "{d:?}");

    // Replica 1 goes down: a StopAll through the router (nginx skips the down replica if
    // it picks it) latches replica 0's robots and says replica 1 was not reached.
    replicas[1].shutdown.cancel();
    drop(streams);
    let [r0, r1] = replicas;
    let _ = tokio::time::timeout(Duration::from_secs(30), r1.done).await;
    for url in [router.clone(), r0.grpc_url()] {
        let e = stop_all(url.clone(), &token["safety"]).await.unwrap_err();
        assert_eq!(e.code(), Code::Unavailable, "{url}: {e:?}");
        assert!(e.message().contains("NOT on replica 1"), "{}", e.message());
        assert_eq!(meta(e.metadata(), UNREACHED_HEADER).as_deref(), Some("1"));
        let d = details(&e);
        assert_eq!(d.robot_ids, [ids[0].clone()], "{d:?}");
        assert!(d.replicas[0].stopped, "{d:?}");
        assert!(!d.replicas[1].stopped, "{d:?}");
        assert!(!d.replicas[1].error.is_empty(), "{d:?}");
        assert!(d.replicas[1].address.contains("127.0.0.1"), "{d:?}");
    }
    drop(r0);
}
