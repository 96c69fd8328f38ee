//! Accepted connections: plain TCP or TLS, with the peer's address and (mutual TLS) the
//! verified client certificate's common name, and a per-client-address connection slot
//! held for the connection's life. TLS handshakes run in their own tasks under a
//! deadline, so a client that stalls its handshake delays nobody else.

use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, OwnedSemaphorePermit, Semaphore};
use tokio_stream::wrappers::ReceiverStream;
use tokio_util::sync::CancellationToken;

use super::tls::{subject_cn, Tls};
use crate::auth::limits::{ClientLimiter, Permit};
pub use crate::auth::PeerInfo;

enum Io {
    Plain(TcpStream),
    Tls(Box<tokio_rustls::server::TlsStream<TcpStream>>),
}

/// One accepted connection.
pub struct Conn {
    io: Io,
    info: PeerInfo,
    _slot: Permit,
    _total: OwnedSemaphorePermit,
}

impl Conn {
    /// The peer.
    pub fn info(&self) -> &PeerInfo {
        &self.info
    }
}

impl tonic::transport::server::Connected for Conn {
    type ConnectInfo = PeerInfo;

    fn connect_info(&self) -> PeerInfo {
        self.info.clone()
    }
}

impl AsyncRead for Conn {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        match &mut self.get_mut().io {
            Io::Plain(s) => Pin::new(s).poll_read(cx, buf),
            Io::Tls(s) => Pin::new(s.as_mut()).poll_read(cx, buf),
        }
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
                    let conn = Conn {
                        io: Io::Plain(stream),
                        info: PeerInfo {
                            addr,
                            cert_cn: None,
                            tls: false,
                        },
                        _slot: slot,
                        _total: total,
                    };
                    if tx.send(Ok(conn)).await.is_err() {
                        return;
                    }
                }
                Some(tls) => {
                    let timeout = options.handshake_timeout;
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
                                let conn = Conn {
                                    io: Io::Tls(Box::new(stream)),
                                    info: PeerInfo {
                                        addr,
                                        cert_cn,
                                        tls: true,
                                    },
                                    _slot: slot,
                                    _total: total,
                                };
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
