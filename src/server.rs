//! The three listeners wired together: REST, unary gRPC and the teleop stream, with one
//! shutdown token. `main` and the integration tests start the service through here.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio_util::sync::CancellationToken;

use crate::api::grpc;
use crate::api::http::{app, AppState};
use crate::config::Config;
use crate::engine::Engine;
use crate::metrics::Metrics;

/// The bound listeners (bind to port 0 in tests and read the addresses back).
pub struct Listeners {
    pub http: TcpListener,
    pub grpc: TcpListener,
    pub teleop: TcpListener,
}

impl Listeners {
    /// Binds the configured addresses.
    pub async fn bind(config: &Config) -> std::io::Result<Self> {
        let s = &config.server;
        Self::bind_addrs(s.http_addr, s.grpc_addr, s.teleop_addr).await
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

/// Why serving stopped.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("HTTP server: {0}")]
    Http(#[from] std::io::Error),
    #[error("gRPC server: {0}")]
    Grpc(#[from] tonic::transport::Error),
}

/// Serves all three listeners until `shutdown` is cancelled. gRPC health reports
/// NOT_SERVING until the engine is warm, and again once shutdown begins; teleop streams
/// get a final HOLD before they close.
pub async fn serve(
    engine: Arc<Engine>,
    metrics: Arc<Metrics>,
    listeners: Listeners,
    shutdown: CancellationToken,
) -> Result<(), ServeError> {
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
    let http = axum::serve(
        listeners.http,
        app(AppState {
            engine: engine.clone(),
            metrics,
        }),
    )
    .with_graceful_shutdown(shutdown.clone().cancelled_owned());
    // One registry of robot sessions for both gRPC ports: StopAll (unary) latches the
    // robots the teleop port drives.
    let sessions = Arc::new(crate::teleop::sessions::Sessions::new(engine.clone()));
    let inference = grpc::serve_inference(
        listeners.grpc,
        engine.clone(),
        sessions.clone(),
        inference_health_service,
        shutdown.clone(),
    );
    let teleop = grpc::serve_teleop(
        listeners.teleop,
        engine,
        sessions,
        teleop_health_service,
        shutdown,
    );
    let (h, i, t) = tokio::join!(
        async { http.await.map_err(ServeError::from) },
        async { inference.await.map_err(ServeError::from) },
        async { teleop.await.map_err(ServeError::from) },
    );
    h.and(i).and(t)
}
