//! The posebridge side: the robot's joints (ListRobots) and the teleop stream, with the
//! generated proto types of the server crate itself (`posebridge::api::grpc::pb`).

use std::path::PathBuf;

use posebridge::api::grpc::pb;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};

use crate::error::BridgeError;

/// How to reach posebridge.
#[derive(Debug, Clone)]
pub struct TeleopConfig {
    /// The teleop endpoint (`http://` or `https://`).
    pub teleop: String,
    /// The unary endpoint (ListRobots).
    pub inference: String,
    /// A PEM CA for TLS.
    pub ca: Option<PathBuf>,
    /// An API key with `teleop:ROBOT` (and read access for ListRobots).
    pub token: Option<String>,
}

/// A robot as the server describes it.
#[derive(Debug, Clone)]
pub struct RobotInfo {
    /// Joint names, the server's order.
    pub joints: Vec<String>,
}

async fn channel(url: &str, ca: &Option<PathBuf>) -> Result<Channel, BridgeError> {
    let connect = |detail: String| BridgeError::Connect {
        url: url.to_string(),
        detail,
    };
    let mut endpoint =
        Endpoint::from_shared(url.to_string()).map_err(|e| connect(e.to_string()))?;
    if let Some(path) = ca {
        let pem = std::fs::read(path).map_err(|e| BridgeError::Ca {
            path: path.display().to_string(),
            detail: e.to_string(),
        })?;
        endpoint = endpoint
            .tls_config(ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pem)))
            .map_err(|e| connect(e.to_string()))?;
    }
    endpoint
        .connect()
        .await
        .map_err(|e| connect(format!("{e} ({e:?})")))
}

fn authorized<T>(message: T, token: &Option<String>) -> Result<tonic::Request<T>, BridgeError> {
    let mut request = tonic::Request::new(message);
    if let Some(token) = token {
        let value = format!("Bearer {token}")
            .parse()
            .map_err(|_| BridgeError::Token)?;
        request.metadata_mut().insert("authorization", value);
    }
    Ok(request)
}

/// The robot's joints, from ListRobots.
pub async fn robot(c: &TeleopConfig, robot: &str) -> Result<RobotInfo, BridgeError> {
    let mut client =
        pb::inference_client::InferenceClient::new(channel(&c.inference, &c.ca).await?);
    let robots = client
        .list_robots(authorized(pb::ListRobotsRequest {}, &c.token)?)
        .await
        .map_err(|status| BridgeError::ListRobots {
            url: c.inference.clone(),
            status: Box::new(status),
        })?
        .into_inner()
        .robots;
    let found = robots.iter().find(|r| r.name == robot);
    match found {
        Some(r) => Ok(RobotInfo {
            joints: r.joints.iter().map(|j| j.name.clone()).collect(),
        }),
        None => Err(BridgeError::UnknownRobot {
            robot: robot.to_string(),
            known: robots.into_iter().map(|r| r.name).collect(),
        }),
    }
}

/// An open stream: what goes up, what comes down, and the session's start.
pub struct Stream {
    /// Requests to the server (states, frames, e-stop, resume, heartbeats).
    pub tx: mpsc::Sender<pb::TeleopRequest>,
    /// The server's replies after `SessionStarted`.
    pub replies: tonic::Streaming<pb::TeleopReply>,
    /// The session's start.
    pub started: pb::SessionStarted,
}

/// Opens the stream with `config` (which carries the measured state) and waits for
/// `SessionStarted`.
pub async fn open(c: &TeleopConfig, config: pb::SessionConfig) -> Result<Stream, BridgeError> {
    let mut client = pb::teleop_client::TeleopClient::new(channel(&c.teleop, &c.ca).await?)
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20);
    // Room for a burst of states and frames; beyond it the newest-input rule means a
    // dropped sample, not a queue of stale ones.
    let (tx, rx) = mpsc::channel(32);
    let first = pb::TeleopRequest {
        msg: Some(pb::teleop_request::Msg::Config(config)),
    };
    tx.send(first).await.map_err(|_| BridgeError::StreamLost {
        detail: "the request channel closed before the config was sent".into(),
    })?;
    let refused = |status| BridgeError::Refused {
        status: Box::new(status),
    };
    let mut replies = client
        .stream(authorized(ReceiverStream::new(rx), &c.token)?)
        .await
        .map_err(refused)?
        .into_inner();
    loop {
        match replies.message().await.map_err(refused)? {
            Some(pb::TeleopReply {
                msg: Some(pb::teleop_reply::Msg::Started(started)),
            }) => {
                return Ok(Stream {
                    tx,
                    replies,
                    started,
                })
            }
            // Nothing precedes SessionStarted; anything else is skipped, not guessed at.
            Some(_) => continue,
            None => {
                return Err(BridgeError::StreamLost {
                    detail: "the stream ended before SessionStarted".into(),
                })
            }
        }
    }
}
