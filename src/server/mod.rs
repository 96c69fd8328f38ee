//! The listeners wired together: REST, unary gRPC and the teleop stream (and optionally a
//! separate metrics listener), each over TLS when configured, behind authentication, with
//! one shutdown token. `main` and the integration tests start the service through here.

pub mod conn;
pub mod rest;
pub mod tls;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;

use crate::api::grpc;
use crate::api::http::auth::HttpAuth;
use crate::api::http::{secured_app, AppState};
use crate::auth::limits::ClientLimiter;
use crate::auth::{Auth, Transport};
use crate::config::Config;
use crate::engine::Engine;
use crate::metrics::Metrics;
use conn::AcceptOptions;
use tls::{Alpn, Tls};

/// The bound listeners (bind to port 0 in tests and read the addresses back).
pub struct Listeners {
    pub http: TcpListener,
    pub grpc: TcpListener,
    pub teleop: TcpListener,
    /// `/metrics` on its own port (`server.metrics_addr`), when configured.
    pub metrics: Option<TcpListener>,
}

impl Listeners {
    /// Binds the configured addresses.
    pub async fn bind(config: &Config) -> std::io::Result<Self> {
        let s = &config.server;
        let mut listeners = Self::bind_addrs(s.http_addr, s.grpc_addr, s.teleop_addr).await?;
        if let Some(addr) = s.metrics_addr {
            listeners.metrics = Some(TcpListener::bind(addr).await?);
        }
        Ok(listeners)
    }

    pub async fn bind_addrs(
        http: SocketAddr,
        grpc: SocketAddr,
        teleop: SocketAddr,
    ) -> std::io::Result<Self> {
        Ok(Self {
            http: TcpListener::bind(http).await?,
            grpc: TcpListener::bind(grpc).await?,
            teleop: TcpListener::bind(teleop).await?,
            metrics: None,
        })
    }

    /// (REST, gRPC, teleop) addresses.
    pub fn addrs(&self) -> std::io::Result<(SocketAddr, SocketAddr, SocketAddr)> {
        Ok((
            self.http.local_addr()?,
            self.grpc.local_addr()?,
            self.teleop.local_addr()?,
        ))
    }
}

/// Why serving stopped (or could not start).
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("HTTP server: {0}")]
    Http(#[from] std::io::Error),
    #[error("gRPC server: {0}")]
    Grpc(#[from] tonic::transport::Error),
    #[error("keys: {0}")]
    Keys(#[from] crate::auth::keys::KeysError),
    #[error("TLS: {0}")]
    Tls(#[from] tls::TlsError),
}

/// Serves all listeners until `shutdown` is cancelled. gRPC health reports NOT_SERVING
/// until the engine is warm, and again once shutdown begins; teleop streams get a final
/// HOLD before they close.
pub async fn serve(
    engine: Arc<Engine>,
    metrics: Arc<Metrics>,
    listeners: Listeners,
    shutdown: CancellationToken,
) -> Result<(), ServeError> {
    let config = engine.config().clone();
    let s = &config.server;
    let auth = Arc::new(Auth::new(&config.auth, &metrics.registry)?);
    let reload = Duration::from_millis(config.tls.reload_interval_ms);
    {
        let (auth, shutdown) = (auth.clone(), shutdown.clone());
        tokio::spawn(async move {
            loop {
                tokio::select! {
                    _ = shutdown.cancelled() => return,
                    _ = tokio::time::sleep(reload) => {}
                }
                auth.reload_if_changed();
            }
        });
    }
    let http_tls = Tls::from_config(&config.tls, Alpn::Http)?;
    let grpc_tls = Tls::from_config(&config.tls, Alpn::Grpc)?;
    for tls in [&http_tls, &grpc_tls].into_iter().flatten() {
        tls.clone().watch(reload, shutdown.clone());
    }
    let requests_per_client = Arc::new(ClientLimiter::new(s.max_requests_per_client));
    let connections = Arc::new(tokio::sync::Semaphore::new(s.max_connections));
    let accept = |tls: &Option<Arc<Tls>>| AcceptOptions {
        tls: tls.clone(),
        per_client: Arc::new(ClientLimiter::new(s.max_connections_per_client)),
        total: connections.clone(),
        handshake_timeout: Duration::from_millis(s.header_read_timeout_ms),
    };
    let (inference_health, inference_health_service) =
        grpc::health("posebridge.v1.Inference").await;
    let (teleop_health, teleop_health_service) = grpc::health("posebridge.v1.Teleop").await;
    {
        let (engine, shutdown) = (engine.clone(), shutdown.clone());
        tokio::spawn(async move {
            while !engine.is_ready() {
                tokio::select! {
                    _ = shutdown.cancelled() => return,
                    _ = tokio::time::sleep(Duration::from_millis(20)) => {}
                }
            }
            inference_health.set(true).await;
            teleop_health.set(true).await;
            shutdown.cancelled().await;
            inference_health.set(false).await;
            teleop_health.set(false).await;
        });
    }
    // One registry of robot sessions for every port: StopAll (unary) latches the robots
    // the teleop port drives, and operators (REST, WebSocket) attach to its sessions.
    let sessions = Arc::new(crate::teleop::sessions::Sessions::new(engine.clone()));
    let state = AppState {
        engine: engine.clone(),
        metrics: metrics.clone(),
        operators: Arc::new(crate::api::http::operator::Operators::new(
            sessions.clone(),
            shutdown.clone(),
        )),
    };
    let router = secured_app(
        state.clone(),
        HttpAuth {
            auth: auth.clone(),
            per_client: requests_per_client.clone(),
        },
    );
    let timeouts = rest::Timeouts {
        header_read: Duration::from_millis(s.header_read_timeout_ms),
        body: rest::BodyRate {
            grace: Duration::from_millis(s.body_grace_ms),
            min_bytes_per_s: s.body_min_bytes_per_s,
        },
    };
    let drain = Duration::from_millis(s.request_timeout_ms.saturating_mul(2));
    let http = rest::serve(
        conn::incoming(listeners.http, accept(&http_tls), shutdown.clone()),
        router,
        timeouts,
        shutdown.clone(),
        drain,
    );
    let metrics_shutdown = shutdown.clone();
    let metrics_listener = async {
        if let Some(listener) = listeners.metrics {
            let router = crate::api::http::metrics_app(state.clone());
            rest::serve(
                // Plain text by design: see `metrics_app`.
                conn::incoming(listener, accept(&None), metrics_shutdown.clone()),
                router,
                timeouts,
                metrics_shutdown,
                drain,
            )
            .await;
        }
    };
    let layer = |transport| grpc::auth::AuthLayer {
        auth: auth.clone(),
        per_client: requests_per_client.clone(),
        transport,
    };
    let inference = grpc::serve_inference(
        conn::incoming(listeners.grpc, accept(&grpc_tls), shutdown.clone()),
        layer(Transport::Grpc),
        engine.clone(),
        sessions.clone(),
        inference_health_service,
        shutdown.clone(),
    );
    let teleop = grpc::serve_teleop(
        conn::incoming(listeners.teleop, accept(&grpc_tls), shutdown.clone()),
        layer(Transport::Teleop),
        engine,
        sessions,
        teleop_health_service,
        shutdown,
    );
    let ((), (), i, t) = tokio::join!(
        http,
        metrics_listener,
        async { inference.await.map_err(ServeError::from) },
        async { teleop.await.map_err(ServeError::from) },
    );
    i.and(t)
}
