//! The configuration's sections and their defaults (the README's TOML block states them;
//! a test keeps it so). Validation lives with [`Config::validate`](super::Config::validate).

use std::net::SocketAddr;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::runtime::backend::{BackendKind, Precision};
use crate::runtime::session::ExecutionProvider;

/// Hands in `/v1/frames` responses.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandsConfig {
    /// Always return hands (else only with `?hands=true`).
    pub enabled: bool,
    /// The robot hand commanded when a request names no `hand_robot` (none by default).
    pub robot: Option<String>,
}

/// Teleop streams: the defaults a session gets and the bounds a client may choose within.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TeleopConfig {
    /// No valid input for this long holds the robot (MoveIt Servo's
    /// `incoming_command_timeout`, 100 ms).
    pub hold_timeout_ms: u64,
    /// The range a session may set its own hold timeout within.
    pub min_hold_timeout_ms: u64,
    pub max_hold_timeout_ms: u64,
    /// The control period: commands are scheduled on multiples of it, and between inputs
    /// a command goes out every period (a hold arrives at most this late after the
    /// timeout).
    pub tick_ms: u64,
    /// Streams open at once; beyond it a new stream is refused (RESOURCE_EXHAUSTED).
    pub max_sessions: usize,
    /// A stream must send its configuration within this long.
    pub config_timeout_ms: u64,
    /// A session asking to take over a robot held by another may do so (else refused).
    pub allow_takeover: bool,
    /// A session may start without a measured robot state, from home (simulation only).
    pub allow_home_start: bool,
    /// A session without valid input for this long ends (its robot slot is freed).
    pub idle_timeout_ms: u64,
    /// Resume needs a measured state at most this old.
    pub max_state_age_ms: u64,
    /// A command's execution time is this far after the control period it is sent in.
    pub execute_delay_ms: u64,
    /// Distinct `robot_id`s the server keeps (their latches and state); beyond it a new
    /// one is refused (RESOURCE_EXHAUSTED).
    pub max_robots: usize,
}

impl Default for TeleopConfig {
    fn default() -> Self {
        Self {
            hold_timeout_ms: 100,
            min_hold_timeout_ms: 20,
            max_hold_timeout_ms: 1_000,
            tick_ms: 10,
            max_sessions: 8,
            config_timeout_ms: 5_000,
            allow_takeover: false,
            allow_home_start: false,
            idle_timeout_ms: 30_000,
            max_state_age_ms: 250,
            execute_delay_ms: 20,
            max_robots: 64,
        }
    }
}

/// This replica's place among the teleop replicas that share the robots (docs/scaling.md).
/// A robot belongs to replica `((crc32(robot_id) >> 16) & 0x7fff) % replicas`, the peer the
/// router's nginx `hash` picks; sessions and robot-keyed requests for another replica's
/// robots are refused, naming the owner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClusterConfig {
    /// How many replicas share the robots (the StatefulSet's `replicas`, the router's peer
    /// count).
    pub replicas: u32,
    /// This replica's ordinal, `0..replicas` (the StatefulSet pod index; the manifests set
    /// it with `POSEBRIDGE_CLUSTER_ORDINAL`).
    pub ordinal: u32,
    /// The unary gRPC address of replica `{ordinal}`, a template (e.g.
    /// `https://posebridge-teleop-{ordinal}:50051`, the per-pod Services): `StopAll` fans
    /// out to every other replica at it. With `replicas > 1`, this or `peers` is required.
    pub peer_url: Option<String>,
    /// The replicas' unary gRPC addresses, by ordinal (instead of `peer_url`; this
    /// replica's own entry is not called).
    pub peers: Vec<String>,
    /// How long a peer has to answer a fanned-out `StopAll` (connect included), ms.
    pub peer_timeout_ms: u64,
    /// PEM CA bundle that verifies the peers' certificates (`https://` peers).
    pub peer_ca_file: Option<PathBuf>,
    /// The name the peers' certificates are checked against (default: the URL's host).
    pub peer_tls_name: Option<String>,
}

impl Default for ClusterConfig {
    fn default() -> Self {
        Self {
            replicas: 1,
            ordinal: 0,
            peer_url: None,
            peers: Vec::new(),
            peer_timeout_ms: 1_000,
            peer_ca_file: None,
            peer_tls_name: None,
        }
    }
}

impl ClusterConfig {
    /// The shard map this replica enforces.
    pub fn shard(&self) -> crate::teleop::shard::Shard {
        crate::teleop::shard::Shard {
            ordinal: self.ordinal,
            replicas: self.replicas,
        }
    }

    /// The unary gRPC address of replica `ordinal` (`peers`, else `peer_url` with
    /// `{ordinal}` replaced); `None` when neither is set.
    ///
    /// ```
    /// let mut c = posebridge::config::ClusterConfig::default();
    /// assert_eq!(c.peer(1), None);
    /// c.peer_url = Some("https://posebridge-teleop-{ordinal}:50051".into());
    /// assert_eq!(c.peer(1).as_deref(), Some("https://posebridge-teleop-1:50051"));
    /// c.peers = vec!["http://a:1".into(), "http://b:2".into()];
    /// assert_eq!(c.peer(1).as_deref(), Some("http://b:2"));
    /// ```
    pub fn peer(&self, ordinal: u32) -> Option<String> {
        if !self.peers.is_empty() {
            return self.peers.get(ordinal as usize).cloned();
        }
        self.peer_url
            .as_ref()
            .map(|t| t.replace("{ordinal}", &ordinal.to_string()))
    }
}

/// Where robot definitions (`<name>.toml` + URDF) are read from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotsConfig {
    /// Found automatically (`./robots`, next to the binary, the source tree) when unset.
    pub dir: Option<PathBuf>,
}

/// Occlusion fill (docs/ik.md chose the defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IkConfig {
    /// Joints below this visibility are filled (or held).
    pub threshold: f32,
    pub method: crate::ik::fill::FillMethod,
    /// A filled elbow whose `expected_error_m` is above this (metres) is an uncertain
    /// fill: the governor slows or holds the robot joints it drives.
    pub max_expected_error_m: f32,
}

impl Default for IkConfig {
    fn default() -> Self {
        Self {
            threshold: 0.5,
            // The most accurate on both hold-outs, single frame and in streams (docs/ik.md).
            method: crate::ik::fill::FillMethod::Mlp,
            max_expected_error_m: crate::robot::retarget::DEFAULT_MAX_EXPECTED_ERROR_M,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServerConfig {
    /// REST listener.
    pub http_addr: SocketAddr,
    /// Unary gRPC (`posebridge.v1.Inference`), health and reflection.
    pub grpc_addr: SocketAddr,
    /// The teleop stream (`posebridge.v1.Teleop`), health and reflection.
    pub teleop_addr: SocketAddr,
    /// Largest request body accepted, in bytes.
    pub max_body_bytes: usize,
    /// How long a request may wait for inference before it is dropped, in milliseconds.
    pub request_timeout_ms: u64,
    /// Frames admitted into the pipeline at once; beyond it requests are refused (429)
    /// before their body is read, so refusals stay fast under overload.
    pub max_in_flight: usize,
    /// The operations port: `/metrics`, `/healthz`, `/readyz` in plain HTTP without keys
    /// (for scrapers and probes; keep it private). Without it `/metrics` is served on the
    /// REST port to `admin` keys only.
    pub metrics_addr: Option<SocketAddr>,
    /// A connection must send a request's headers (and its TLS handshake) within this
    /// long; it is also how long an idle keep-alive connection stays open.
    pub header_read_timeout_ms: u64,
    /// A request body must arrive at `body_min_bytes_per_s` on average after this grace.
    pub body_grace_ms: u64,
    /// The slowest average body upload rate accepted (after the grace); it holds for
    /// REST bodies and unary gRPC request messages alike.
    pub body_min_bytes_per_s: u64,
    /// A connection with no request in progress this long is closed, on every listener
    /// (an open teleop stream is a request in progress; HTTP/1.1 keep-alive is usually
    /// cut sooner, by `header_read_timeout_ms`).
    pub idle_timeout_ms: u64,
    /// HTTP/2 (gRPC, and REST over HTTP/2) sends a PING this often on every connection...
    pub http2_keepalive_interval_ms: u64,
    /// ...and drops the connection if the PING is not answered within this long: a dead
    /// or frozen peer holds nothing.
    pub http2_keepalive_timeout_ms: u64,
    /// Requests of one client address in progress at once (REST and unary gRPC).
    pub max_requests_per_client: usize,
    /// Open connections of one client address.
    pub max_connections_per_client: usize,
    /// Open connections of the whole server, every listener together.
    pub max_connections: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RuntimeConfig {
    /// The inference runtime: `onnxruntime` or `openvino`.
    pub backend: BackendKind,
    /// The precision tier: `exact` (fp32), `fast` (bf16 detectors) or `fastest` (bf16
    /// detectors and landmarks); the two bf16 tiers need `backend = "openvino"`.
    pub precision: Precision,
    /// Path of `libonnxruntime.so`; found automatically when unset.
    pub ort_library: Option<PathBuf>,
    /// Path of `libopenvino_c.so`; found automatically when unset.
    pub openvino_library: Option<PathBuf>,
    /// Whether OpenVINO keeps compiled models in a cache directory, so that later starts
    /// import them instead of compiling every model again.
    pub openvino_cache: bool,
    /// The cache directory (created 0700; used only if this user's alone); unset:
    /// `$CACHE_DIRECTORY`, `$XDG_CACHE_HOME/posebridge` or `~/.cache/posebridge`, in an
    /// `openvino-<release>` subdirectory.
    pub openvino_cache_dir: Option<PathBuf>,
    /// Directory holding the ONNX models and `manifest.json`; found automatically when unset.
    pub models_dir: Option<PathBuf>,
    pub execution_provider: ExecutionProvider,
    /// Sessions (worker threads) per model.
    pub workers: usize,
    /// One intra-op pool for the process, or one per session.
    pub thread_pool: ThreadPool,
    /// Intra-op threads: of the global pool, or of each session.
    pub intra_threads: usize,
    /// Niceness added to inference threads (0..=19), so HTTP answers (refusals, probes)
    /// are not queued behind inference for the CPU.
    pub worker_nice: i32,
    /// Whether idle intra-op threads spin. With the global pool this is the lowest
    /// latency; with per-session pools it is the slowest (see docs/performance.md).
    pub spinning: bool,
    /// Intra-op threads of the teleop lane: the pose models' own sessions that streams
    /// run on while few are active, so one frame uses every core. 0: no lane, streams
    /// share the REST pool.
    pub teleop_threads: usize,
    /// Streams use the lane while at most this many are open; beyond it, one frame per
    /// core (the pool) holds more frames per second than all cores per frame.
    pub teleop_lane_streams: usize,
}

/// Where sessions' intra-op threads come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ThreadPool {
    /// One pool shared by every session: it may spin between runs without starving a
    /// sibling session's pool; the lowest single-frame latency. Set once per process, by
    /// the first engine loaded.
    Global,
    /// A pool per session: the highest throughput with one thread per session.
    #[default]
    PerSession,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BatchingConfig {
    pub max_batch: usize,
    /// 0 = greedy: batch whatever accumulated while the workers were busy.
    pub max_queue_delay_ms: u64,
    pub queue_capacity: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PoseConfig {
    pub min_detection_confidence: f32,
    pub min_presence_confidence: f32,
    pub max_people: usize,
    /// Frames with more pixels are refused before decoding.
    pub max_pixels: u64,
}

/// Log line format.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    #[default]
    Text,
    Json,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoggingConfig {
    pub format: LogFormat,
    /// A `tracing` filter, e.g. `info,posebridge=debug`; `RUST_LOG` overrides it.
    pub filter: String,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            http_addr: SocketAddr::from(([127, 0, 0, 1], 8080)),
            grpc_addr: SocketAddr::from(([127, 0, 0, 1], 50051)),
            teleop_addr: SocketAddr::from(([127, 0, 0, 1], 50052)),
            max_body_bytes: 16 << 20,
            request_timeout_ms: 2_000,
            max_in_flight: 16,
            metrics_addr: None,
            header_read_timeout_ms: 5_000,
            body_grace_ms: 2_000,
            body_min_bytes_per_s: 16 << 10,
            idle_timeout_ms: 60_000,
            http2_keepalive_interval_ms: 20_000,
            http2_keepalive_timeout_ms: 10_000,
            max_requests_per_client: 32,
            max_connections_per_client: 64,
            max_connections: 1024,
        }
    }
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            backend: BackendKind::default(),
            precision: Precision::Exact,
            ort_library: None,
            openvino_library: None,
            openvino_cache: true,
            openvino_cache_dir: None,
            models_dir: None,
            execution_provider: ExecutionProvider::Cpu,
            workers: 2,
            thread_pool: ThreadPool::PerSession,
            intra_threads: 1,
            worker_nice: 5,
            spinning: false,
            teleop_threads: 2,
            teleop_lane_streams: 1,
        }
    }
}

impl Default for BatchingConfig {
    fn default() -> Self {
        Self {
            // The sweep in docs/performance.md: batching buys nothing on CPU.
            max_batch: 1,
            max_queue_delay_ms: 0,
            queue_capacity: 64,
        }
    }
}

impl Default for PoseConfig {
    fn default() -> Self {
        Self {
            min_detection_confidence: 0.5,
            min_presence_confidence: 0.5,
            max_people: 1,
            max_pixels: 16_000_000,
        }
    }
}

impl Default for LoggingConfig {
    fn default() -> Self {
        Self {
            format: LogFormat::Text,
            filter: "info,ort=warn".to_string(),
        }
    }
}
