//! gRPC by hand over a raw HTTP/2 connection (the `h2` crate), for tests that must
//! control every byte: part of a message, a trickle, a cut socket.

use std::net::SocketAddr;
use std::time::Duration;

use bytes::{BufMut, Bytes, BytesMut};
use tokio::net::TcpStream;
use tonic::codegen::http;

/// A gRPC message frame: not compressed, 4-byte big-endian length, the message.
pub fn grpc_frame(message: &[u8]) -> Bytes {
    let mut b = BytesMut::with_capacity(5 + message.len());
    b.put_u8(0);
    b.put_u32(message.len() as u32);
    b.put_slice(message);
    b.freeze()
}

/// An HTTP/2 client connection; the task owning the socket (abort it to cut the
/// connection). `reset`: the socket closes with an RST (SO_LINGER 0) rather than a FIN,
/// as a crashed host looks.
pub async fn connect(
    addr: SocketAddr,
    reset: bool,
) -> (h2::client::SendRequest<Bytes>, tokio::task::JoinHandle<()>) {
    let tcp = TcpStream::connect(addr).await.unwrap();
    if reset {
        // Deprecated because a non-zero linger blocks the thread on drop; zero does not
        // block, it resets.
        #[allow(deprecated)]
        tcp.set_linger(Some(Duration::ZERO)).unwrap();
    }
    let (client, connection) = h2::client::handshake(tcp).await.unwrap();
    let task = tokio::spawn(async move {
        let _ = connection.await;
    });
    (client, task)
}

/// Starts a gRPC call of `path` whose request body the caller then sends.
pub async fn call(
    client: &mut h2::client::SendRequest<Bytes>,
    addr: SocketAddr,
    path: &str,
) -> (h2::client::ResponseFuture, h2::SendStream<Bytes>) {
    let mut ready = client.clone().ready().await.unwrap();
    let request = http::Request::post(format!("http://{addr}{path}"))
        .header("content-type", "application/grpc")
        .header("te", "trailers")
        .body(())
        .unwrap();
    let call = ready.send_request(request, false).unwrap();
    *client = ready;
    call
}

/// The `grpc-status` and `posebridge-kind` of a finished call (in the trailers, or in
/// the headers of a trailers-only answer).
pub async fn status(response: h2::client::ResponseFuture) -> (String, String) {
    let response = response.await.unwrap();
    let get = |h: &http::HeaderMap, k: &str| {
        h.get(k)
            .map(|v| v.to_str().unwrap().to_string())
            .unwrap_or_default()
    };
    if response.headers().contains_key("grpc-status") {
        let h = response.headers();
        return (get(h, "grpc-status"), get(h, "posebridge-kind"));
    }
    let mut body = response.into_body();
    while let Some(data) = body.data().await {
        let _ = data;
    }
    let trailers = body.trailers().await.unwrap().unwrap_or_default();
    (
        get(&trailers, "grpc-status"),
        get(&trailers, "posebridge-kind"),
    )
}
