//! Operator stations over HTTP: `POST /v1/robots/{robot_id}/frames` and `/keypoints` for
//! plain clients, and the `/v1/robots/{robot_id}/operate` WebSocket for continuous
//! streaming (docs/operator.md). The attach, the session and its checks are
//! `crate::teleop::operator`; this translates.
//!
//! A REST operator holds the robot by a lease: its first request attaches it (named after
//! its key, `rest:KEY` or `rest` without keys), later requests of the same key reuse the
//! attachment, and [`REST_LEASE`] after its last request it detaches (the session's
//! watchdog has held the robot long before). So a client posting frames does not attach
//! and detach per frame, and another operator is refused meanwhile. A refused request
//! (no controller, a refused input) takes no lease and extends none.

pub mod rest;
pub mod wire;
pub mod ws;

use std::collections::HashMap;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use tokio::sync::broadcast;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

use super::error::ApiError;
use crate::teleop::operator::{AttachRequest, OperatorOutput, Port, Refusal};
use crate::teleop::sessions::Sessions;

/// How long a REST operator stays attached after its last request.
pub const REST_LEASE: Duration = Duration::from_secs(5);
/// Outputs a REST request may fall behind by before it misses its result (then it times
/// out; the session is not affected).
const REST_FANOUT: usize = 64;

/// What the operator routes share.
pub struct Operators {
    pub sessions: Arc<Sessions>,
    /// Cancelled when the server shuts down: WebSockets close.
    pub shutdown: CancellationToken,
    leases: Mutex<HashMap<String, Arc<Lease>>>,
}

/// A REST operator's attachment.
struct Lease {
    client_id: String,
    operator_id: String,
    port: Port,
    outputs: broadcast::Sender<Arc<OperatorOutput>>,
    touched: Mutex<Instant>,
    /// Cancelled when the lease ended (taken over, lapsed, or refused its first input).
    ended: CancellationToken,
}

/// A lease, its outputs for this request, and whether this request made it.
type Leased = (Arc<Lease>, broadcast::Receiver<Arc<OperatorOutput>>, bool);

impl Lease {
    /// An input was taken: the lease runs [`REST_LEASE`] from now.
    fn touch(&self) {
        *self.touched.lock().unwrap_or_else(PoisonError::into_inner) = Instant::now();
    }
}

impl Operators {
    pub fn new(sessions: Arc<Sessions>, shutdown: CancellationToken) -> Self {
        Self {
            sessions,
            shutdown,
            leases: Mutex::default(),
        }
    }

    /// The lease of `client_id` on `robot_id`: the live one, or (`true`) a new attachment,
    /// refused while another operator is attached or no controller holds the robot. The
    /// caller touches it once its input is taken.
    fn lease(self: &Arc<Self>, robot_id: &str, client_id: &str) -> Result<Leased, ApiError> {
        let mut leases = self.leases.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(l) = leases.get(robot_id).filter(|l| !l.ended.is_cancelled()) {
            if l.client_id == client_id {
                return Ok((l.clone(), l.outputs.subscribe(), false));
            }
        }
        let mut attached = self.sessions.attach_controlled(
            robot_id,
            &AttachRequest {
                client_id,
                take_over: false,
            },
        )?;
        let (outputs, rx) = broadcast::channel(REST_FANOUT);
        let lease = Arc::new(Lease {
            client_id: client_id.to_string(),
            operator_id: attached.info.operator_id.clone(),
            port: attached.port(),
            outputs,
            touched: Mutex::new(Instant::now()),
            ended: CancellationToken::new(),
        });
        leases.insert(robot_id.to_string(), lease.clone());
        drop(leases);
        let (this, l, robot_id) = (self.clone(), lease.clone(), robot_id.to_string());
        // Reads the attachment's outputs (so it is never a slow operator) and fans them
        // out to the requests waiting; ends the lease when it lapses or is taken over.
        tokio::spawn(async move {
            loop {
                let touched = *l.touched.lock().unwrap_or_else(PoisonError::into_inner);
                tokio::select! {
                    o = attached.outputs.recv() => match o {
                        Some(o) => {
                            let _ = l.outputs.send(Arc::new(o));
                        }
                        None => break,
                    },
                    _ = attached.displaced.cancelled() => break,
                    _ = l.ended.cancelled() => break,
                    _ = tokio::time::sleep_until(touched + REST_LEASE) => {
                        let now = *l.touched.lock().unwrap_or_else(PoisonError::into_inner);
                        if now == touched {
                            break;
                        }
                    }
                }
            }
            l.ended.cancel();
            let mut leases = this.leases.lock().unwrap_or_else(PoisonError::into_inner);
            if leases.get(&robot_id).is_some_and(|x| Arc::ptr_eq(x, &l)) {
                leases.remove(&robot_id);
            }
            drop(leases);
            drop(attached);
        });
        Ok((lease, rx, true))
    }
}

/// The HTTP error of a refused operator input or request.
pub fn refusal(r: Refusal) -> ApiError {
    match r {
        Refusal::NoController { robot_id } => ApiError::NoController { robot_id },
        Refusal::Detached { robot_id } | Refusal::Busy { robot_id } => {
            ApiError::Detached { robot_id }
        }
    }
}

/// How the operator's key names it.
pub fn client_id(principal: Option<&crate::auth::Principal>, prefix: &str) -> String {
    match principal.and_then(|p| p.key_id()) {
        Some(k) => format!("{prefix}:{k}"),
        None => prefix.to_string(),
    }
}

/// Waits for the result of input `tag` (the first step built from it or a newer input)
/// until `timeout`.
async fn result_of(
    lease: &Lease,
    rx: &mut broadcast::Receiver<Arc<OperatorOutput>>,
    tag: u64,
    field: &str,
    timeout: Duration,
) -> Result<Arc<crate::teleop::types::Step>, ApiError> {
    let robot_id = lease.port.robot_id().to_string();
    let wait = async {
        loop {
            let o = match rx.recv().await {
                Ok(o) => o,
                Err(broadcast::error::RecvError::Lagged(_)) => continue,
                Err(broadcast::error::RecvError::Closed) => {
                    return Err(ApiError::Detached {
                        robot_id: robot_id.clone(),
                    })
                }
            };
            match &*o {
                OperatorOutput::Result { tag: t, step } if *t >= tag => return Ok(step.clone()),
                OperatorOutput::Rejected {
                    tag: Some(t),
                    message,
                } if *t == tag => {
                    return Err(ApiError::InputRejected {
                        field: field.to_string(),
                        message: message.clone(),
                    })
                }
                OperatorOutput::ControllerLeft => {
                    return Err(ApiError::NoController {
                        robot_id: robot_id.clone(),
                    })
                }
                OperatorOutput::TakenOver { .. } => {
                    return Err(ApiError::Detached {
                        robot_id: robot_id.clone(),
                    })
                }
                OperatorOutput::Result { .. }
                | OperatorOutput::Rejected { .. }
                | OperatorOutput::Controller(_)
                | OperatorOutput::Event(_) => {}
            }
        }
    };
    tokio::select! {
        r = wait => r,
        _ = lease.ended.cancelled() => Err(ApiError::Detached { robot_id: robot_id.clone() }),
        _ = tokio::time::sleep(timeout) => Err(ApiError::NoResult {
            waited_ms: timeout.as_millis() as u64,
        }),
    }
}
