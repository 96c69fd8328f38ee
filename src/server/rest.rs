//! The REST accept loop on hyper-util: HTTP/1.1 and HTTP/2 (ALPN or prior knowledge) over
//! plain TCP or TLS, with a header-read timeout (which is also the HTTP/1.1 keep-alive
//! idle timeout), HTTP/2 keepalive pings, the connection idle timeout (each request is
//! tracked until its response is sent), a minimum body rate, the peer's [`PeerInfo`] in
//! every request's extensions, and graceful shutdown.

use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use axum::Router;
use futures::StreamExt;
use hyper::body::{Body, Frame, SizeHint};
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use hyper_util::server::conn::auto;
use tokio::time::{Instant, Sleep};
use tokio_util::sync::CancellationToken;
use tower::ServiceExt;

use super::conn::{Conn, PeerInfo, Tracked};

/// The REST connection limits.
#[derive(Clone, Copy, Debug)]
pub struct Timeouts {
    /// Headers of each request (and the wait for the next one on a kept-alive
    /// connection) must arrive within this long.
    pub header_read: Duration,
    /// The body rate rule, see [`BodyRate`].
    pub body: BodyRate,
    /// HTTP/2 PING interval, and how long an answer may take before the connection is
    /// dropped.
    pub keepalive_interval: Duration,
    pub keepalive_timeout: Duration,
}

/// A body must have delivered `min_bytes_per_s × (t − grace)` bytes by time `t` after the
/// request's headers, so a client trickling bytes cannot hold a connection (or anything
/// it was given) for long, while a slow but honest link still gets `grace + size / rate`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyRate {
    pub grace: Duration,
    pub min_bytes_per_s: u64,
}

impl BodyRate {
    /// The configured rule (`server.body_grace_ms`, `server.body_min_bytes_per_s`).
    pub fn of(s: &crate::config::ServerConfig) -> Self {
        Self {
            grace: Duration::from_millis(s.body_grace_ms),
            min_bytes_per_s: s.body_min_bytes_per_s,
        }
    }

    /// How long after the headers the body may take to deliver its first `received`
    /// bytes plus one more.
    ///
    /// ```
    /// use std::time::Duration;
    /// use posebridge::server::rest::BodyRate;
    /// let r = BodyRate { grace: Duration::from_secs(2), min_bytes_per_s: 1000 };
    /// assert_eq!(r.allowed(0), Duration::from_millis(2001)); // the first byte: grace + 1 ms
    /// assert_eq!(r.allowed(999), Duration::from_secs(3));
    /// assert_eq!(r.allowed(u64::MAX), Duration::MAX); // saturates, never overflows
    /// ```
    pub fn allowed(&self, received: u64) -> Duration {
        let rate = self.min_bytes_per_s.max(1);
        let ms = received.saturating_add(1).saturating_mul(1000) / rate;
        match Duration::from_millis(ms).checked_add(self.grace) {
            Some(d) if ms < u64::MAX / 1000 => d,
            _ => Duration::MAX,
        }
    }
}

/// The error a body gives when it falls below the minimum rate.
#[derive(Debug, thiserror::Error)]
#[error("request body too slow: at least {min_bytes_per_s} bytes/s after {grace_ms} ms are required; {received} bytes arrived in {elapsed_ms} ms")]
pub struct BodyTooSlow {
    pub min_bytes_per_s: u64,
    pub grace_ms: u128,
    pub received: u64,
    pub elapsed_ms: u128,
}

/// A request body that fails with [`BodyTooSlow`] when it falls below the rate, and
/// records in `done` whether it was read to the end.
pub struct RateBody<B> {
    inner: B,
    rate: BodyRate,
    started: Instant,
    received: u64,
    timer: Pin<Box<Sleep>>,
    done: Arc<AtomicBool>,
}

impl<B: Body> RateBody<B> {
    pub fn new(inner: B, rate: BodyRate, done: Arc<AtomicBool>) -> Self {
        let started = Instant::now();
        done.store(inner.is_end_stream(), Ordering::Relaxed);
        Self {
            inner,
            rate,
            started,
            received: 0,
            timer: Box::pin(tokio::time::sleep_until(deadline(started, rate.allowed(0)))),
            done,
        }
    }
}

fn deadline(started: Instant, allowed: Duration) -> Instant {
    // Far enough that it never fires, for a saturated allowance.
    started
        .checked_add(allowed)
        .unwrap_or_else(|| started + Duration::from_secs(86_400 * 365))
}

impl<B> Body for RateBody<B>
where
    B: Body<Data = bytes::Bytes> + Unpin,
    B::Error: Into<axum::BoxError>,
{
    type Data = bytes::Bytes;
    type Error = axum::BoxError;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Self::Data>, Self::Error>>> {
        let this = self.get_mut();
        match Pin::new(&mut this.inner).poll_frame(cx) {
            Poll::Ready(Some(Ok(frame))) => {
                if let Some(data) = frame.data_ref() {
                    this.received = this.received.saturating_add(data.len() as u64);
                    let next = deadline(this.started, this.rate.allowed(this.received));
                    this.timer.as_mut().reset(next);
                }
                Poll::Ready(Some(Ok(frame)))
            }
            Poll::Ready(Some(Err(e))) => Poll::Ready(Some(Err(e.into()))),
            Poll::Ready(None) => {
                this.done.store(true, Ordering::Relaxed);
                Poll::Ready(None)
            }
            Poll::Pending => match this.timer.as_mut().poll(cx) {
                Poll::Ready(()) => Poll::Ready(Some(Err(Box::new(BodyTooSlow {
                    min_bytes_per_s: this.rate.min_bytes_per_s,
                    grace_ms: this.rate.grace.as_millis(),
                    received: this.received,
                    elapsed_ms: this.started.elapsed().as_millis(),
                })))),
                Poll::Pending => Poll::Pending,
            },
        }
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

/// Serves `router` on every connection of `incoming` until `shutdown`; then lets
/// in-flight requests finish (at most `drain`).
pub async fn serve(
    mut incoming: impl futures::Stream<Item = std::io::Result<Conn>> + Unpin,
    router: Router,
    timeouts: Timeouts,
    shutdown: CancellationToken,
    drain: Duration,
) {
    let graceful = hyper_util::server::graceful::GracefulShutdown::new();
    let mut builder = auto::Builder::new(TokioExecutor::new());
    builder
        .http1()
        .timer(TokioTimer::new())
        .header_read_timeout(timeouts.header_read)
        .keep_alive(true);
    builder
        .http2()
        .timer(TokioTimer::new())
        .keep_alive_interval(Some(timeouts.keepalive_interval))
        .keep_alive_timeout(timeouts.keepalive_timeout)
        .max_concurrent_streams(64);
    loop {
        let conn = tokio::select! {
            _ = shutdown.cancelled() => break,
            c = incoming.next() => c,
        };
        let Some(conn) = conn else { break };
        let Ok(conn) = conn else { continue };
        let info: PeerInfo = conn.info().clone();
        let activity = conn.activity();
        let router = router.clone();
        let rate = timeouts.body;
        let service = hyper::service::service_fn(
            move |mut request: hyper::Request<hyper::body::Incoming>| {
                request.extensions_mut().insert(info.clone());
                // In progress until its response is sent (the connection's idle timeout).
                let guard = activity.begin();
                if request.headers().contains_key(hyper::header::UPGRADE) {
                    // An upgraded connection (WebSocket) keeps its own liveness rules.
                    activity.pin();
                }
                let http1 = request.version() <= hyper::Version::HTTP_11;
                let done = Arc::new(AtomicBool::new(false));
                let request =
                    request.map(|b| axum::body::Body::new(RateBody::new(b, rate, done.clone())));
                let response = router.clone().oneshot(request);
                async move {
                    let mut response = response.await?;
                    // Answered before the body was read (a refusal): the rest of the body must
                    // not be taken for the next request, so the connection closes, and says so.
                    if http1 && !done.load(Ordering::Relaxed) {
                        response.headers_mut().insert(
                            hyper::header::CONNECTION,
                            hyper::header::HeaderValue::from_static("close"),
                        );
                    }
                    let response = response.map(|b| axum::body::Body::new(Tracked::new(b, guard)));
                    Ok::<_, std::convert::Infallible>(response)
                }
            },
        );
        let connection = builder
            .serve_connection_with_upgrades(TokioIo::new(conn), service)
            .into_owned();
        let connection = graceful.watch(connection);
        tokio::spawn(async move {
            if let Err(e) = connection.await {
                tracing::debug!(error = %e, "HTTP connection ended with an error");
            }
        });
    }
    if tokio::time::timeout(drain, graceful.shutdown())
        .await
        .is_err()
    {
        tracing::warn!("HTTP connections still open after the drain period; closing them");
    }
}
