//! `StopAll` across the cluster. Robots are sharded over the teleop replicas, so a stop
//! that latched only the replica it reached would leave the others' robots moving. The
//! replica that receives a `StopAll` latches its own robots first (nothing waits on the
//! network), then fans the call out to every other replica (`[cluster]` peer addresses),
//! in parallel, each bounded by `cluster.peer_timeout_ms`, carrying the caller's
//! credential (each peer authenticates it again) and a marker so the peer stops its own
//! robots and does not fan out again. The answer lists every replica's robots; a peer
//! that could not be stopped makes the call UNAVAILABLE, naming it, never hidden.

use std::time::Duration;

use prost::Message as _;
use tonic::metadata::{AsciiMetadataValue, MetadataMap};
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint};
use tonic::{Code, Request, Response, Status};

use super::error::status;
use super::pb;
use crate::config::ClusterConfig;
use crate::teleop::sessions::Sessions;

/// On a `StopAll` one replica fans out to another: the sender's ordinal. The receiver
/// stops its own robots only (no second fan-out, so no loops).
pub const PEER_HEADER: &str = "x-posebridge-stop-all-from";
/// On a `StopAll` that did not stop every replica: their ordinals, comma-separated.
pub const UNREACHED_HEADER: &str = "x-posebridge-unreached";
/// The type URL of the [`pb::StopAllResponse`] in the UNAVAILABLE status' details.
pub const DETAILS_TYPE_URL: &str = "type.googleapis.com/posebridge.v1.StopAllResponse";

/// `google.rpc.Status`, the conventional content of `grpc-status-details-bin`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct RpcStatus {
    #[prost(int32, tag = "1")]
    pub code: i32,
    #[prost(string, tag = "2")]
    pub message: String,
    #[prost(message, repeated, tag = "3")]
    pub details: Vec<RpcAny>,
}

/// `google.protobuf.Any`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct RpcAny {
    #[prost(string, tag = "1")]
    pub type_url: String,
    #[prost(bytes = "vec", tag = "2")]
    pub value: Vec<u8>,
}

/// Latches every robot of this replica and, unless the call is itself a fan-out, of every
/// peer; `by` is the caller's key id (who may release the stops).
pub async fn stop_all(
    sessions: &Sessions,
    cluster: &ClusterConfig,
    request: Request<pb::StopAllRequest>,
    by: Option<&str>,
) -> Result<Response<pb::StopAllResponse>, Status> {
    let forwarded = forwarded(request.metadata());
    let from_peer = request.metadata().contains_key(PEER_HEADER);
    let reason = request.into_inner().reason;
    // Here first: a slow or absent peer never delays this replica's robots.
    let local = sessions
        .stop_all(&reason, by)
        .map_err(|e| status(&e.into()))?;
    let ordinal = cluster.ordinal;
    let mut replicas = vec![pb::ReplicaStop {
        ordinal,
        stopped: true,
        robot_ids: local,
        error: String::new(),
        address: String::new(),
    }];
    if !from_peer {
        let calls = (0..cluster.replicas)
            .filter(|&o| o != ordinal)
            .map(|o| stop_peer(cluster, o, &reason, &forwarded));
        replicas.extend(futures::future::join_all(calls).await);
    }
    replicas.sort_by_key(|r| r.ordinal);
    let mut robot_ids: Vec<String> = replicas
        .iter()
        .flat_map(|r| r.robot_ids.iter().cloned())
        .collect();
    robot_ids.sort();
    robot_ids.dedup();
    let response = pb::StopAllResponse {
        robot_ids,
        replicas,
    };
    let unreached: Vec<&pb::ReplicaStop> =
        response.replicas.iter().filter(|r| !r.stopped).collect();
    if unreached.is_empty() {
        tracing::warn!(robots = ?response.robot_ids, reason, from_peer, "stop all");
        return Ok(Response::new(response));
    }
    let names: Vec<String> = unreached
        .iter()
        .map(|r| format!("replica {} ({}): {}", r.ordinal, r.address, r.error))
        .collect();
    let ordinals: Vec<String> = unreached.iter().map(|r| r.ordinal.to_string()).collect();
    let message = format!(
        "stop all latched {} robots on the replicas reached, but NOT on {}; stop those robots another way",
        response.robot_ids.len(),
        names.join("; ")
    );
    tracing::error!(robots = ?response.robot_ids, unreached = %names.join("; "), "stop all incomplete");
    let details = RpcStatus {
        code: Code::Unavailable as i32,
        message: message.clone(),
        details: vec![RpcAny {
            type_url: DETAILS_TYPE_URL.to_string(),
            value: response.encode_to_vec(),
        }],
    };
    let mut s = Status::with_details(Code::Unavailable, message, details.encode_to_vec().into());
    if let Ok(v) = ordinals.join(",").parse() {
        s.metadata_mut().insert(UNREACHED_HEADER, v);
    }
    Err(s)
}

/// What a fan-out carries from the caller's request: its credential and request id.
fn forwarded(m: &MetadataMap) -> Vec<(&'static str, AsciiMetadataValue)> {
    ["authorization", crate::api::request_id::HEADER]
        .into_iter()
        .filter_map(|k| m.get(k).map(|v| (k, v.clone())))
        .collect()
}

/// `StopAll` on replica `ordinal`, within the peer timeout.
async fn stop_peer(
    cluster: &ClusterConfig,
    ordinal: u32,
    reason: &str,
    forwarded: &[(&'static str, AsciiMetadataValue)],
) -> pb::ReplicaStop {
    let address = cluster.peer(ordinal).unwrap_or_default();
    let timeout = Duration::from_millis(cluster.peer_timeout_ms);
    let call = async {
        let mut endpoint = Endpoint::from_shared(address.clone())
            .map_err(|e| format!("bad address: {e}"))?
            .connect_timeout(timeout)
            .timeout(timeout);
        if address.starts_with("https://") {
            endpoint = endpoint
                .tls_config(tls(cluster).await?)
                .map_err(|e| format!("TLS: {}", chain(&e)))?;
        }
        let channel = endpoint
            .connect()
            .await
            .map_err(|e| format!("connect: {}", chain(&e)))?;
        let mut request = Request::new(pb::StopAllRequest {
            reason: reason.to_string(),
        });
        let m = request.metadata_mut();
        m.insert(PEER_HEADER, cluster.ordinal.into());
        for (k, v) in forwarded {
            m.insert(*k, v.clone());
        }
        pb::inference_client::InferenceClient::new(channel)
            .stop_all(request)
            .await
            .map(|r| r.into_inner().robot_ids)
            .map_err(|s| format!("{:?}: {}", s.code(), s.message()))
    };
    let result = match tokio::time::timeout(timeout, call).await {
        Ok(r) => r,
        Err(_) => Err(format!("no answer within {} ms", timeout.as_millis())),
    };
    let (stopped, robot_ids, error) = match result {
        Ok(ids) => (true, ids, String::new()),
        Err(e) => (false, Vec::new(), e),
    };
    pb::ReplicaStop {
        ordinal,
        stopped,
        robot_ids,
        error,
        address,
    }
}

/// The peers' TLS: their certificates verified against `peer_ca_file` (read per call, so
/// a rotated CA is used at once), named `peer_tls_name` when set.
async fn tls(cluster: &ClusterConfig) -> Result<ClientTlsConfig, String> {
    let path = cluster
        .peer_ca_file
        .as_ref()
        .ok_or("cluster.peer_ca_file is unset")?;
    let pem = tokio::fs::read(path)
        .await
        .map_err(|e| format!("cluster.peer_ca_file {}: {e}", path.display()))?;
    let tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem));
    Ok(match &cluster.peer_tls_name {
        Some(name) => tls.domain_name(name.clone()),
        None => tls,
    })
}

/// An error and its sources (tonic's transport error alone says only "transport error").
fn chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        text.push_str(": ");
        text.push_str(&s.to_string());
        source = s.source();
    }
    text
}
