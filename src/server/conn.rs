//! Accepted connections: plain TCP or TLS, with the peer's address and (mutual TLS) the
//! verified client certificate's common name, and a per-client-address connection slot
//! held for the connection's life. TLS handshakes run in their own tasks under a
//! deadline, so a client that stalls its handshake delays nobody else. A connection with
//! no request in progress for `idle_timeout` is closed ([`Activity`]): HTTP/2 keepalive
//! pings only find dead peers, and a live one that opens a connection and sends nothing
//! would otherwise hold its connection slot for ever.

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, OwnedSemaphorePermit, Semaphore};
use tokio::time::{Instant, Sleep};
use tokio_stream::wrappers::ReceiverStream;
use tokio_util::sync::CancellationToken;

use super::tls::{subject_cn, Tls};
use crate::auth::limits::{ClientLimiter, Permit};
pub use crate::auth::PeerInfo;

enum Io {
    Plain(TcpStream),
    Tls(Box<tokio_rustls::server::TlsStream<TcpStream>>),
}

/// What is in progress on one connection: requests (HTTP/2 streams) open, and when the
/// last one ended. The server's services hold an [`ActivityGuard`] per request; the
/// connection reads it to tell idle from busy.
#[derive(Debug)]
pub struct Activity {
    open: AtomicUsize,
    /// Milliseconds after `epoch` at which the last request ended (or the connection
    /// opened).
    last_end_ms: AtomicU64,
    epoch: Instant,
}

impl Activity {
    fn new() -> Arc<Self> {
        Arc::new(Self {
            open: AtomicUsize::new(0),
            last_end_ms: AtomicU64::new(0),
            epoch: Instant::now(),
        })
    }

    /// A request starts; it counts as in progress until the guard drops.
    pub fn begin(self: &Arc<Self>) -> ActivityGuard {
        self.open.fetch_add(1, Ordering::AcqRel);
        ActivityGuard(self.clone())
    }

    /// The connection is handed over to a protocol of its own (an HTTP upgrade such as a
    /// WebSocket), which keeps its own liveness rules: it is never idle to us again.
    pub fn pin(&self) {
        self.open.fetch_add(1, Ordering::AcqRel);
    }

    /// When an idle connection may be closed: `None` while a request is in progress.
    fn idle_deadline(&self, idle: Duration) -> Option<Instant> {
        if self.open.load(Ordering::Acquire) > 0 {
            return None;
        }
        let last = Duration::from_millis(self.last_end_ms.load(Ordering::Acquire));
        Some(self.epoch + last + idle)
    }
}

/// One request in progress on a connection (see [`Activity::begin`]).
#[derive(Debug)]
pub struct ActivityGuard(Arc<Activity>);

impl Drop for ActivityGuard {
    fn drop(&mut self) {
        let a = &self.0;
        let now = a.epoch.elapsed().as_millis().min(u64::MAX as u128) as u64;
        a.last_end_ms.fetch_max(now, Ordering::AcqRel);
        a.open.fetch_sub(1, Ordering::AcqRel);
    }
}

/// The idle timer of a connection.
struct Idle {
    after: Duration,
    timer: Pin<Box<Sleep>>,
}

impl Idle {
    /// Whether the connection has been idle for `after`; registers the waker otherwise.
    fn expired(&mut self, cx: &mut Context<'_>, activity: &Activity) -> bool {
        while self.timer.as_mut().poll(cx).is_ready() {
            let next = match activity.idle_deadline(self.after) {
                // Busy: look again in one period.
                None => Instant::now() + self.after,
                Some(at) if at <= Instant::now() => return true,
                Some(at) => at,
            };
            self.timer.as_mut().reset(next);
        }
        false
    }
}

/// One accepted connection.
pub struct Conn {
    io: Io,
    info: PeerInfo,
    activity: Arc<Activity>,
    idle: Option<Idle>,
    _slot: Permit,
    _total: OwnedSemaphorePermit,
}

impl Conn {
    fn new(
        io: Io,
        info: PeerInfo,
        idle: Option<Duration>,
        slot: Permit,
        total: OwnedSemaphorePermit,
    ) -> Self {
        Self {
            io,
            info,
            activity: Activity::new(),
            idle: idle.map(|after| Idle {
                after,
                timer: Box::pin(tokio::time::sleep(after)),
            }),
            _slot: slot,
            _total: total,
        }
    }

    /// The peer.
    pub fn info(&self) -> &PeerInfo {
        &self.info
    }

    /// The connection's requests in progress, for its idle timeout.
    pub fn activity(&self) -> Arc<Activity> {
        self.activity.clone()
    }
}

/// What a gRPC request learns of its connection (tonic puts it in the request's
/// extensions): the peer, and the activity that `server::track` counts it in.
#[derive(Clone, Debug)]
pub struct ConnInfo {
    pub peer: PeerInfo,
    pub activity: Arc<Activity>,
}

impl tonic::transport::server::Connected for Conn {
    type ConnectInfo = ConnInfo;

    fn connect_info(&self) -> ConnInfo {
        ConnInfo {
            peer: self.info.clone(),
            activity: self.activity.clone(),
        }
    }
}

impl AsyncRead for Conn {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        let read = match &mut this.io {
            Io::Plain(s) => Pin::new(s).poll_read(cx, buf),
            Io::Tls(s) => Pin::new(s.as_mut()).poll_read(cx, buf),
        };
        // Nothing to read and nothing in progress for the idle period: end of stream, so
        // the protocol closes the connection as if the peer had.
        if read.is_pending() {
            if let Some(idle) = &mut this.idle {
                if idle.expired(cx, &this.activity) {
                    tracing::debug!(client = %this.info.addr, "idle connection closed");
                    return Poll::Ready(Ok(()));
                }
            }
        }
        read
    }
}

impl AsyncWrite for Conn {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        match &mut self.get_mut().io {
            Io::Plain(s) => Pin::new(s).poll_write(cx, buf),
            Io::Tls(s) => Pin::new(s.as_mut()).poll_write(cx, buf),
        }
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        match &mut self.get_mut().io {
            Io::Plain(s) => Pin::new(s).poll_flush(cx),
            Io::Tls(s) => Pin::new(s.as_mut()).poll_flush(cx),
        }
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        match &mut self.get_mut().io {
            Io::Plain(s) => Pin::new(s).poll_shutdown(cx),
            Io::Tls(s) => Pin::new(s.as_mut()).poll_shutdown(cx),
        }
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        match &mut self.get_mut().io {
            Io::Plain(s) => Pin::new(s).poll_write_vectored(cx, bufs),
            Io::Tls(s) => Pin::new(s.as_mut()).poll_write_vectored(cx, bufs),
        }
    }

    fn is_write_vectored(&self) -> bool {
        match &self.io {
            Io::Plain(s) => s.is_write_vectored(),
            Io::Tls(s) => s.is_write_vectored(),
        }
    }
}

/// How connections are accepted on one listener.
#[derive(Clone)]
pub struct AcceptOptions {
    pub tls: Option<Arc<Tls>>,
    /// Connections per client address.
    pub per_client: Arc<ClientLimiter>,
    /// Connections of the whole server (every listener shares it), so what unread
    /// requests and bodies can hold is bounded in total, not only per connection.
    pub total: Arc<Semaphore>,
    /// The TLS handshake must finish within this long.
    pub handshake_timeout: Duration,
    /// A connection with no request in progress this long is closed (`None`: never).
    pub idle_timeout: Option<Duration>,
}

/// Accepts connections until `shutdown`, yielding them (TLS already negotiated) as a
/// stream for hyper or tonic.
pub fn incoming(
    listener: TcpListener,
    options: AcceptOptions,
    shutdown: CancellationToken,
) -> ReceiverStream<io::Result<Conn>> {
    let (tx, rx) = mpsc::channel(64);
    tokio::spawn(async move {
        loop {
            let accepted = tokio::select! {
                _ = shutdown.cancelled() => return,
                a = listener.accept() => a,
            };
            let (stream, addr) = match accepted {
                Ok(a) => a,
                Err(e) => {
                    // Out of file descriptors and the like: back off, keep serving.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            };
            let Ok(total) = options.total.clone().try_acquire_owned() else {
                tracing::debug!(client = %addr, "connection refused: server.max_connections are open");
                continue;
            };
            let Ok(slot) = options.per_client.acquire(addr.ip()) else {
                tracing::debug!(client = %addr, "connection refused: too many from this address");
                continue;
            };
            let _ = stream.set_nodelay(true);
            let tx = tx.clone();
            match options.tls.clone() {
                None => {
                    let info = PeerInfo {
                        addr,
                        cert_cn: None,
                        tls: false,
                    };
                    let conn =
                        Conn::new(Io::Plain(stream), info, options.idle_timeout, slot, total);
                    if tx.send(Ok(conn)).await.is_err() {
                        return;
                    }
                }
                Some(tls) => {
                    let timeout = options.handshake_timeout;
                    let idle = options.idle_timeout;
                    tokio::spawn(async move {
                        let handshake = tls.acceptor().accept(stream);
                        match tokio::time::timeout(timeout, handshake).await {
                            Ok(Ok(stream)) => {
                                let cert_cn = stream
                                    .get_ref()
                                    .1
                                    .peer_certificates()
                                    .and_then(|c| c.first())
                                    .and_then(|c| subject_cn(c));
                                let info = PeerInfo {
                                    addr,
                                    cert_cn,
                                    tls: true,
                                };
                                let io = Io::Tls(Box::new(stream));
                                let conn = Conn::new(io, info, idle, slot, total);
                                let _ = tx.send(Ok(conn)).await;
                            }
                            Ok(Err(e)) => {
                                tracing::debug!(client = %addr, error = %e, "TLS handshake failed")
                            }
                            Err(_) => {
                                tracing::debug!(client = %addr, "TLS handshake timed out")
                            }
                        }
                    });
                }
            }
        }
    });
    ReceiverStream::new(rx)
}

/// A response body that keeps its request counted as in progress (an [`ActivityGuard`])
/// until it is sent or dropped: a stream's response lives as long as the stream.
pub struct Tracked<B> {
    inner: B,
    _guard: ActivityGuard,
}

impl<B> Tracked<B> {
    pub fn new(inner: B, guard: ActivityGuard) -> Self {
        Self {
            inner,
            _guard: guard,
        }
    }
}

impl<B: hyper::body::Body + Unpin> hyper::body::Body for Tracked<B> {
    type Data = B::Data;
    type Error = B::Error;

    fn poll_frame(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<hyper::body::Frame<Self::Data>, Self::Error>>> {
        Pin::new(&mut self.get_mut().inner).poll_frame(cx)
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> hyper::body::SizeHint {
        self.inner.size_hint()
    }
}
