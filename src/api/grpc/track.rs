//! The transport layer outside every gRPC port's authentication: it counts each call as
//! in progress on its connection (so the connection's idle timeout leaves open streams
//! alone, see `server::conn::Activity`), hands the peer to the auth layer, and holds a
//! unary call's request message to the minimum body rate, so a client that trickles
//! its message cannot hold the address's and the key's request slots (which the auth
//! layer takes before the message is read) for longer than `grace + size / rate`.

use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::task::{Context, Poll};

use http_body_util::BodyExt;
use tonic::Status;

use crate::server::conn::{ConnInfo, PeerInfo, Tracked};
use crate::server::rest::{BodyRate, BodyTooSlow, RateBody};

/// The layer (`Server::builder().layer(TrackLayer { .. })`, outside the auth layer).
#[derive(Clone, Copy, Debug)]
pub struct TrackLayer {
    /// The rate unary request messages must keep (`None`: not checked, e.g. on the
    /// teleop port, whose request is a long-lived stream).
    pub unary_rate: Option<BodyRate>,
}

impl<S> tower::Layer<S> for TrackLayer {
    type Service = Track<S>;

    fn layer(&self, inner: S) -> Self::Service {
        Track {
            inner,
            layer: *self,
        }
    }
}

/// See [`TrackLayer`].
#[derive(Clone, Debug)]
pub struct Track<S> {
    inner: S,
    layer: TrackLayer,
}

type Req = http::Request<tonic::body::Body>;
type Resp = http::Response<tonic::body::Body>;

/// Whether `path` is a unary method, whose one request message is read before the
/// handler runs (health checks are tiny; reflection and teleop are streams).
fn unary(path: &str) -> bool {
    path.starts_with("/posebridge.v1.Inference/")
}

/// How the message of [`too_slow`] starts (`wire::recode` counts it by this).
pub const TOO_SLOW: &str = "the request message arrived too slowly";

/// The status of a message that arrived too slowly: the client's pace, not our fault,
/// and not worth a retry at the same pace.
pub fn too_slow(e: &BodyTooSlow) -> Status {
    let mut s = Status::deadline_exceeded(format!(
        "{TOO_SLOW} (server.body_min_bytes_per_s after server.body_grace_ms): {e}"
    ));
    s.metadata_mut().insert(
        "posebridge-kind",
        tonic::metadata::MetadataValue::from_static("body_too_slow"),
    );
    s
}

impl<S> tower::Service<Req> for Track<S>
where
    S: tower::Service<Req, Response = Resp> + Clone + Send + 'static,
    S::Future: Send + 'static,
{
    type Response = Resp;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<Resp, S::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut request: Req) -> Self::Future {
        // The clone that was polled ready serves this call (tower's rule).
        let clone = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, clone);
        let conn = request.extensions().get::<ConnInfo>().cloned();
        let guard = conn.as_ref().map(|c| c.activity.begin());
        if let Some(c) = conn {
            request.extensions_mut().insert::<PeerInfo>(c.peer);
        }
        if let (Some(rate), true) = (self.layer.unary_rate, unary(request.uri().path())) {
            request = request.map(|body| {
                let done = Arc::new(AtomicBool::new(false));
                let checked = RateBody::new(body, rate, done).map_err(|e| {
                    match e.downcast::<BodyTooSlow>() {
                        Ok(slow) => Box::new(too_slow(&slow)) as axum::BoxError,
                        Err(e) => e,
                    }
                });
                tonic::body::Body::new(checked)
            });
        }
        Box::pin(async move {
            let response = inner.call(request).await?;
            Ok(match guard {
                Some(guard) => response.map(|b| tonic::body::Body::new(Tracked::new(b, guard))),
                None => response,
            })
        })
    }
}
