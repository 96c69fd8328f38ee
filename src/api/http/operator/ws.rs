//! `GET /v1/robots/{robot_id}/operate`: an operator station over a WebSocket
//! (docs/operator.md has the messages). A `hello` first (with the key when the client
//! cannot send headers), then binary frames, keypoints, e-stops, resumes and pings in;
//! results, the controller's state, events and pongs out.

use std::time::Duration;

use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Path, State};
use axum::response::Response;
use serde::Deserialize;
use serde_json::{json, Value};

use super::rest::checked_keypoints;
use super::wire::result;
use crate::api::http::AppState;
use crate::auth::audit::Event as Audit;
use crate::auth::{AuthError, PeerInfo, Principal, Scope, Transport};
use crate::request::KeypointIn;
use crate::teleop::error::TeleopError;
use crate::teleop::operator::{AttachRequest, Attached, OperatorOutput, Port, Refusal};
use crate::teleop::sessions::check_reason;
use crate::teleop::types::SessionInput;

/// A send that does not complete in this long ends the connection (a client that does
/// not read is not waited for).
const SEND_TIMEOUT: Duration = Duration::from_secs(5);
/// The largest JSON message (hello, keypoints, e-stop...): 33 keypoints are a few KiB, so
/// anything near the frame limit is refused before it is parsed, not parsed on the
/// connection's task (binary frames may use the whole `server.max_body_bytes`).
pub const MAX_TEXT_BYTES: usize = 64 * 1024;
/// The longest `client_id` a hello may name (it appears in events, logs and audits).
pub const MAX_CLIENT_ID: usize = 128;

/// Put in a request's extensions by the auth middleware when a WebSocket came without a
/// credential: the handler authenticates the `hello`'s `api_key` with it.
#[derive(Clone, Debug)]
pub struct HelloAuth(pub std::sync::Arc<crate::auth::Auth>);

#[derive(Debug, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
enum ClientMessage {
    Hello {
        #[serde(default)]
        api_key: Option<String>,
        #[serde(default)]
        take_over: bool,
        #[serde(default = "yes")]
        hands: bool,
        /// How events name this operator (default: its key).
        #[serde(default)]
        client_id: Option<String>,
    },
    Keypoints {
        #[serde(default)]
        capture_us: u64,
        keypoints: Vec<KeypointIn>,
    },
    Estop {
        #[serde(default)]
        reason: String,
    },
    Resume,
    Ping {
        #[serde(default)]
        client_time_us: u64,
    },
}

fn yes() -> bool {
    true
}

/// Operator station WebSocket (the upgrade; messages in docs/operator.md).
pub async fn operate(
    State(state): State<AppState>,
    Path(robot_id): Path<String>,
    principal: Option<axum::Extension<Principal>>,
    hello_auth: Option<axum::Extension<HelloAuth>>,
    peer: Option<axum::Extension<PeerInfo>>,
    ws: WebSocketUpgrade,
) -> Result<Response, crate::api::http::error::ApiError> {
    // Before the upgrade: a malformed robot id is a 422 naming it, not an open socket.
    crate::teleop::settings::check_robot_id("robot_id", &robot_id)
        .map_err(crate::engine::EngineError::InvalidInput)?;
    let limit = state.engine.config().server.max_body_bytes;
    let known = Known {
        principal: principal.map(|p| p.0),
        hello_auth: hello_auth.map(|h| h.0 .0),
        peer: peer.map(|p| p.0),
    };
    Ok(ws
        .max_message_size(limit + 8)
        .max_frame_size(limit + 8)
        .on_upgrade(move |socket| async move {
            let mut c = Conn { socket };
            if let Err(fatal) = session(&mut c, &state, &robot_id, known).await {
                let _ = c.send(fatal.message()).await;
                let _ = c
                    .socket
                    .send(Message::Close(Some(CloseFrame {
                        code: fatal.close_code(),
                        reason: "".into(),
                    })))
                    .await;
            }
        }))
}

/// What the HTTP request said about the client.
struct Known {
    principal: Option<Principal>,
    hello_auth: Option<std::sync::Arc<crate::auth::Auth>>,
    peer: Option<PeerInfo>,
}

struct Conn {
    socket: WebSocket,
}

/// Why the connection ends, told to the client before it closes.
struct Fatal {
    code: &'static str,
    field: Option<&'static str>,
    message: String,
}

impl Fatal {
    fn new(code: &'static str, field: Option<&'static str>, message: impl Into<String>) -> Self {
        Self {
            code,
            field,
            message: message.into(),
        }
    }

    fn message(&self) -> Value {
        json!({"type": "error", "code": self.code, "field": self.field, "message": self.message})
    }

    /// 1008 (policy) for refusals, 1011 never (nothing here is the server's fault), 1000
    /// for an orderly end.
    fn close_code(&self) -> u16 {
        match self.code {
            "unauthenticated" | "forbidden" | "already_attached" | "taken_over" => 1008,
            "shutting_down" => 1001,
            "too_large" => 1009,
            "detached"
            | "invalid_argument"
            | "timeout"
            | "overloaded"
            | "rate_limited"
            | "concurrency_limited" => 1008,
            _ => 1000,
        }
    }
}

fn auth_fatal(e: &AuthError) -> Fatal {
    let field = match e {
        AuthError::Missing | AuthError::Malformed | AuthError::Invalid { .. } => Some("api_key"),
        AuthError::Forbidden { .. } | AuthError::Limited(_) => None,
    };
    Fatal::new(e.kind(), field, e.to_string())
}

fn teleop_fatal(e: &TeleopError) -> Fatal {
    let code = match e {
        TeleopError::OperatorHeld { .. } | TeleopError::Held { .. } => "already_attached",
        TeleopError::TooManyRobots { .. } | TeleopError::TooManySessions { .. } => "overloaded",
        TeleopError::Busy { .. } => "unavailable",
        TeleopError::NoController { .. } => "no_controller",
        TeleopError::NotOwner(_) => "wrong_replica",
        TeleopError::Engine(e) => e.kind(),
    };
    Fatal::new(code, None, e.to_string())
}

/// A `client_id` the operator named: printable, at most [`MAX_CLIENT_ID`] bytes (refused,
/// not cut: events and audits must name the station it said it is).
fn check_client_id(n: &str) -> Result<(), Fatal> {
    if n.len() <= MAX_CLIENT_ID && n.chars().all(|c| !c.is_control()) {
        Ok(())
    } else {
        Err(Fatal::new(
            "invalid_argument",
            Some("client_id"),
            format!("at most {MAX_CLIENT_ID} bytes, no control characters"),
        ))
    }
}

/// A WebSocket protocol error (a message over the size limit, a malformed frame, a reset).
fn wire_fatal(e: &axum::Error) -> Fatal {
    let text = crate::auth::truncated(&e.to_string());
    // axum hides tungstenite's error type; its capacity error reads "Space limit exceeded:
    // Message too long: N > MAX" (tungstenite::error::Error::Capacity).
    let too_large = text.contains("Space limit exceeded");
    if too_large {
        Fatal::new("too_large", Some("message"), text)
    } else {
        Fatal::new("closed", None, text)
    }
}

impl Conn {
    async fn send(&mut self, v: Value) -> Result<(), Fatal> {
        let text = v.to_string();
        match tokio::time::timeout(SEND_TIMEOUT, self.socket.send(Message::Text(text.into()))).await
        {
            Ok(Ok(())) => Ok(()),
            Ok(Err(e)) => Err(Fatal::new("closed", None, e.to_string())),
            Err(_) => Err(Fatal::new("timeout", None, "the client does not read")),
        }
    }

    async fn event(&mut self, kind: &str, detail: impl Into<String>) -> Result<(), Fatal> {
        self.send(json!({"type": "event", "kind": kind, "detail": detail.into()}))
            .await
    }
}

/// The hello: within the teleop configuration timeout, first.
async fn hello(
    c: &mut Conn,
    timeout: Duration,
) -> Result<(Option<String>, bool, bool, Option<String>), Fatal> {
    let first = tokio::time::timeout(timeout, c.socket.recv())
        .await
        .map_err(|_| {
            Fatal::new(
                "invalid_argument",
                Some("hello"),
                format!("no hello within {} ms", timeout.as_millis()),
            )
        })?;
    let text = match first {
        Some(Ok(Message::Text(t))) => t,
        Some(Ok(_)) => {
            return Err(Fatal::new(
                "invalid_argument",
                Some("hello"),
                "the first message must be a JSON hello",
            ))
        }
        Some(Err(e)) => return Err(wire_fatal(&e)),
        None => return Err(Fatal::new("closed", None, "closed before its hello")),
    };
    if text.len() > MAX_TEXT_BYTES {
        return Err(Fatal::new(
            "invalid_argument",
            Some("hello"),
            format!(
                "{} bytes; a JSON message is at most {MAX_TEXT_BYTES}",
                text.len()
            ),
        ));
    }
    match serde_json::from_str::<ClientMessage>(text.as_str()) {
        Ok(ClientMessage::Hello {
            api_key,
            take_over,
            hands,
            client_id,
        }) => Ok((api_key, take_over, hands, client_id)),
        Ok(_) => Err(Fatal::new(
            "invalid_argument",
            Some("type"),
            "the first message must be a hello",
        )),
        Err(e) => Err(Fatal::new(
            "invalid_argument",
            Some("hello"),
            crate::auth::truncated(&e.to_string()),
        )),
    }
}

/// The connection: hello, checks, attach, then messages both ways until either ends.
async fn session(
    c: &mut Conn,
    state: &AppState,
    robot_id: &str,
    known: Known,
) -> Result<(), Fatal> {
    let operators = state.operators.clone();
    let (api_key, take_over, hands, named) = hello(c, operators.sessions.config_timeout()).await?;
    let principal = match (known.principal, &known.hello_auth) {
        (Some(p), _) => Some(p),
        (None, Some(auth)) => {
            let header = api_key.map(|k| format!("Bearer {k}"));
            let peer = known.peer.as_ref();
            Some(
                auth.authenticate(
                    header.as_deref().map(str::as_bytes),
                    peer.and_then(|p| p.cert_cn.as_deref()),
                    peer.map(|p| p.addr),
                    Transport::Http,
                )
                .map_err(|e| auth_fatal(&e))?,
            )
        }
        // A router without authentication (tests of the handlers).
        (None, None) => None,
    };
    let _permit = match &principal {
        Some(p) => {
            p.require_teleop(robot_id).map_err(|e| auth_fatal(&e))?;
            if take_over {
                p.require(&Scope::Admin).map_err(|e| auth_fatal(&e))?;
            }
            Some(p.admit_session().map_err(|e| auth_fatal(&e))?)
        }
        None => None,
    };
    let client_id = match named {
        Some(n) if !n.is_empty() => {
            check_client_id(&n)?;
            n
        }
        _ => super::client_id(principal.as_ref(), "ws"),
    };
    let attached = operators
        .sessions
        .attach(
            robot_id,
            &AttachRequest {
                client_id: &client_id,
                take_over,
            },
        )
        .map_err(|e| teleop_fatal(&e))?;
    if let Some(p) = &principal {
        p.audit(Audit::SessionStart, Some(robot_id), "operator");
        if take_over {
            p.audit(Audit::Takeover, Some(robot_id), "operator");
        }
    }
    let r = run(c, state, robot_id, attached, principal.as_ref(), hands).await;
    if let Some(p) = &principal {
        p.audit(Audit::SessionEnd, Some(robot_id), "operator");
    }
    r
}

async fn run(
    c: &mut Conn,
    state: &AppState,
    robot_id: &str,
    mut attached: Attached,
    principal: Option<&Principal>,
    hands: bool,
) -> Result<(), Fatal> {
    let port = attached.port();
    let controller = port.controller();
    c.send(json!({
        "type": "attached",
        "robot_id": robot_id,
        "robot": controller.robot,
        "operator_id": attached.info.operator_id,
        "joint_names": controller.joint_names,
    }))
    .await?;
    let shutdown = state.operators.shutdown.clone();
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => {
                return Err(Fatal::new("shutting_down", None, "the server is shutting down"));
            }
            o = attached.outputs.recv() => match o {
                Some(o) => out(c, o, hands).await?,
                None => {
                    return Err(Fatal::new(
                        "detached",
                        None,
                        "detached: this operator did not read its results in time",
                    ))
                }
            },
            m = c.socket.recv() => match m {
                Some(Ok(m)) => {
                    if !inbound(c, &port, m, principal).await? {
                        return Ok(());
                    }
                }
                // The wire failed (an oversized or malformed frame): told, then detached.
                Some(Err(e)) => return Err(wire_fatal(&e)),
                // The client closed: detach.
                None => return Ok(()),
            },
        }
    }
}

/// One output to the client; a takeover ends the connection.
async fn out(c: &mut Conn, o: OperatorOutput, hands: bool) -> Result<(), Fatal> {
    match o {
        OperatorOutput::Controller(s) => {
            let mut v = serde_json::to_value(&s).unwrap_or_default();
            v["type"] = json!("controller");
            c.send(v).await
        }
        OperatorOutput::Result { step, .. } => {
            let mut v = serde_json::to_value(result(&step, hands)).unwrap_or_default();
            v["type"] = json!("result");
            c.send(v).await
        }
        OperatorOutput::Rejected { message, .. } => c.event("input_rejected", message).await,
        OperatorOutput::Event(e) => c.event(e.kind(), e.detail()).await,
        OperatorOutput::ControllerLeft => {
            c.event(
                "controller_left",
                "the robot's controller left; waiting for the next one",
            )
            .await
        }
        OperatorOutput::TakenOver { by } => {
            c.event("taken_over", format!("taken over by {by}")).await?;
            Err(Fatal::new(
                "already_attached",
                None,
                format!("taken over by {by}"),
            ))
        }
    }
}

fn refused(r: &Refusal) -> &'static str {
    match r {
        Refusal::NoController { .. } => "no controller",
        Refusal::Detached { .. } => "detached",
        Refusal::Busy { .. } => "busy",
    }
}

/// One message from the client; false when it closed.
async fn inbound(
    c: &mut Conn,
    port: &Port,
    m: Message,
    principal: Option<&Principal>,
) -> Result<bool, Fatal> {
    let robot_id = port.robot_id().to_string();
    let text = match m {
        Message::Binary(b) => {
            if b.len() < 8 {
                c.event(
                    "input_rejected",
                    "frame: 8 bytes of capture_us, then the image",
                )
                .await?;
                return Ok(true);
            }
            let mut t = [0u8; 8];
            t.copy_from_slice(&b[..8]);
            let input = SessionInput::Encoded {
                bytes: b.slice(8..),
                capture_us: u64::from_le_bytes(t),
            };
            if let Err(r) = port.submit(input) {
                c.event("input_rejected", format!("{}: {r}", refused(&r)))
                    .await?;
            }
            return Ok(true);
        }
        Message::Text(t) if t.len() > MAX_TEXT_BYTES => {
            let detail = format!(
                "message: {} bytes; a JSON message is at most {MAX_TEXT_BYTES} (frames go in binary messages)",
                t.len()
            );
            c.event("input_rejected", detail).await?;
            return Ok(true);
        }
        Message::Text(t) => t,
        Message::Close(_) => return Ok(false),
        Message::Ping(_) | Message::Pong(_) => return Ok(true),
    };
    let message = match serde_json::from_str::<ClientMessage>(text.as_str()) {
        Ok(m) => m,
        Err(e) => {
            let detail = crate::auth::truncated(&format!("message: {e}"));
            c.event("input_rejected", detail).await?;
            return Ok(true);
        }
    };
    match message {
        ClientMessage::Hello { .. } => {
            c.event("input_rejected", "hello: sent once, first").await?;
        }
        ClientMessage::Keypoints {
            capture_us,
            keypoints,
        } => {
            let submitted = checked_keypoints(keypoints)
                .map_err(|e| e.to_string())
                .and_then(|keypoints| {
                    port.submit(SessionInput::Keypoints {
                        keypoints,
                        capture_us,
                    })
                    .map_err(|r| format!("{}: {r}", refused(&r)))
                });
            if let Err(detail) = submitted {
                c.event("input_rejected", detail).await?;
            }
        }
        ClientMessage::Estop { reason } => {
            // Never refused: an oversized reason latches without it, and the client is told.
            let checked = check_reason("reason", &reason);
            let reason = if checked.is_ok() {
                reason
            } else {
                String::new()
            };
            let reason = if reason.is_empty() {
                "operator e-stop".to_string()
            } else {
                reason
            };
            if let Some(p) = principal {
                p.audit(Audit::EStop, Some(&robot_id), &reason);
            }
            port.estop(&reason, principal.and_then(|p| p.key_id()));
            if let Err(i) = checked {
                c.event(
                    "input_rejected",
                    format!("{i}; the e-stop was latched without it"),
                )
                .await?;
            }
        }
        ClientMessage::Resume => {
            let set_by = port.latch().get().and_then(|s| s.by);
            let allowed = match principal {
                Some(p) => p.may_release(set_by.as_deref(), &robot_id),
                None => Ok(()),
            };
            let r = allowed.and_then(|()| {
                port.resume()
                    .map_err(|r| format!("resume: {}: {r}", refused(&r)))
            });
            if let Err(detail) = r {
                c.event("input_rejected", detail).await?;
            }
        }
        ClientMessage::Ping { client_time_us } => {
            c.send(json!({
                "type": "pong",
                "client_time_us": client_time_us,
                "server_time_us": crate::teleop::run::now_us(),
            }))
            .await?;
        }
    }
    Ok(true)
}
