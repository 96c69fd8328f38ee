//! The service configuration: one typed struct with defaults that run out of the box,
//! optionally read from a TOML file, overridden by command-line flags and environment
//! variables, and validated in one place.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::runtime::backend::{BackendKind, Precision};
use crate::runtime::session::ExecutionProvider;

mod security;
pub use security::{AuthConfig, AuthMode, TlsConfig};

/// Everything the service can be configured with.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    pub server: ServerConfig,
    pub runtime: RuntimeConfig,
    pub batching: BatchingConfig,
    pub pose: PoseConfig,
    pub ik: IkConfig,
    pub robots: RobotsConfig,
    pub teleop: TeleopConfig,
    pub hands: HandsConfig,
    pub logging: LoggingConfig,
    pub memory: MemoryConfig,
    pub auth: AuthConfig,
    pub tls: TlsConfig,
}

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
            max_expected_error_m: 0.1,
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
    /// The slowest average body upload rate accepted (after the grace).
    pub body_min_bytes_per_s: u64,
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
            max_requests_per_client: 32,
            max_connections_per_client: 64,
            max_connections: 1024,
        }
    }
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            backend: BackendKind::Onnxruntime,
            precision: Precision::Exact,
            ort_library: None,
            openvino_library: None,
            models_dir: None,
            execution_provider: ExecutionProvider::Cpu,
            workers: 2,
            thread_pool: ThreadPool::PerSession,
            intra_threads: 1,
            worker_nice: 5,
            spinning: false,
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

/// A configuration that cannot be used, naming the field.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ConfigError {
    #[error("config file {path}: {message}")]
    File { path: PathBuf, message: String },
    #[error("{field} = {value}: {reason}")]
    Invalid {
        field: &'static str,
        value: String,
        reason: &'static str,
    },
    #[error("refusing to serve {field} = {addr} without API keys: create one with `posebridge keys create --file keys.toml --id NAME --scopes infer` and set auth.keys_file, or set auth.mode = \"none\" to serve without authentication")]
    Unauthenticated {
        field: &'static str,
        addr: SocketAddr,
    },
}

fn check<T: std::fmt::Display>(
    ok: bool,
    field: &'static str,
    value: T,
    reason: &'static str,
) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            field,
            value: value.to_string(),
            reason,
        })
    }
}

impl Config {
    /// Reads a TOML file; missing sections and fields take their defaults.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::File {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        toml::from_str(&text).map_err(|e| ConfigError::File {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }

    /// The configuration as JSON for the start-up log, with the value of every field
    /// whose name suggests a secret replaced. None exists today; this keeps a future
    /// token or password out of the logs by default.
    ///
    /// ```
    /// let c = posebridge::config::Config::default();
    /// assert_eq!(c.redacted()["server"]["grpc_addr"], "127.0.0.1:50051");
    /// let v = serde_json::json!({"a": {"api_token": "s3cret", "port": 1}});
    /// assert_eq!(posebridge::config::redact(v)["a"]["api_token"], "<redacted>");
    /// ```
    pub fn redacted(&self) -> serde_json::Value {
        redact(serde_json::to_value(self).unwrap_or_default())
    }

    /// Checks every bound; the first violation is returned.
    ///
    /// ```
    /// use posebridge::config::{Config, ConfigError};
    /// assert!(Config::default().validate().is_ok());
    /// let mut c = Config::default();
    /// c.batching.max_batch = 0;
    /// assert!(matches!(c.validate(), Err(ConfigError::Invalid { field: "batching.max_batch", .. })));
    /// c.batching.max_batch = 64; // the upper bound is allowed
    /// assert!(c.validate().is_ok());
    /// ```
    pub fn validate(&self) -> Result<(), ConfigError> {
        let s = &self.server;
        check(
            s.max_body_bytes >= 1024,
            "server.max_body_bytes",
            s.max_body_bytes,
            "must be at least 1024",
        )?;
        check(
            (1..=600_000).contains(&s.request_timeout_ms),
            "server.request_timeout_ms",
            s.request_timeout_ms,
            "must be 1..=600000",
        )?;
        // Zero would refuse every frame with 429.
        check(
            s.max_in_flight >= 1,
            "server.max_in_flight",
            s.max_in_flight,
            "must be at least 1",
        )?;
        let r = &self.runtime;
        check(
            (1..=64).contains(&r.workers),
            "runtime.workers",
            r.workers,
            "must be 1..=64",
        )?;
        check(
            (1..=256).contains(&r.intra_threads),
            "runtime.intra_threads",
            r.intra_threads,
            "must be 1..=256",
        )?;
        crate::runtime::backend::check_combination(
            r.backend,
            r.precision,
            r.execution_provider,
            r.thread_pool == ThreadPool::Global,
        )
        .map_err(|(field, value, reason)| ConfigError::Invalid {
            field,
            value,
            reason,
        })?;
        let b = &self.batching;
        check(
            (1..=64).contains(&b.max_batch),
            "batching.max_batch",
            b.max_batch,
            "must be 1..=64",
        )?;
        check(
            b.max_queue_delay_ms <= 1_000,
            "batching.max_queue_delay_ms",
            b.max_queue_delay_ms,
            "must be 0..=1000",
        )?;
        check(
            (1..=100_000).contains(&b.queue_capacity),
            "batching.queue_capacity",
            b.queue_capacity,
            "must be 1..=100000",
        )?;
        let t = &self.teleop;
        check(
            t.min_hold_timeout_ms >= 1 && t.min_hold_timeout_ms <= t.max_hold_timeout_ms,
            "teleop.min_hold_timeout_ms",
            t.min_hold_timeout_ms,
            "must be at least 1 and at most teleop.max_hold_timeout_ms",
        )?;
        check(
            (t.min_hold_timeout_ms..=t.max_hold_timeout_ms).contains(&t.hold_timeout_ms),
            "teleop.hold_timeout_ms",
            t.hold_timeout_ms,
            "must be within [min_hold_timeout_ms, max_hold_timeout_ms]",
        )?;
        check(
            (1..=t.min_hold_timeout_ms).contains(&t.tick_ms),
            "teleop.tick_ms",
            t.tick_ms,
            "must be 1..=teleop.min_hold_timeout_ms",
        )?;
        check(
            (1..=1024).contains(&t.max_sessions),
            "teleop.max_sessions",
            t.max_sessions,
            "must be 1..=1024",
        )?;
        check(
            (1..=600_000).contains(&t.config_timeout_ms),
            "teleop.config_timeout_ms",
            t.config_timeout_ms,
            "must be 1..=600000",
        )?;
        check(
            (t.max_hold_timeout_ms..=3_600_000).contains(&t.idle_timeout_ms),
            "teleop.idle_timeout_ms",
            t.idle_timeout_ms,
            "must be teleop.max_hold_timeout_ms..=3600000",
        )?;
        check(
            (1..=10_000).contains(&t.max_state_age_ms),
            "teleop.max_state_age_ms",
            t.max_state_age_ms,
            "must be 1..=10000",
        )?;
        check(
            (t.tick_ms..=1_000).contains(&t.execute_delay_ms),
            "teleop.execute_delay_ms",
            t.execute_delay_ms,
            "must be teleop.tick_ms..=1000",
        )?;
        check(
            (1..=100_000).contains(&t.max_robots),
            "teleop.max_robots",
            t.max_robots,
            "must be 1..=100000",
        )?;
        let p = &self.pose;
        let unit = |v: f32| (0.0..=1.0).contains(&v);
        check(
            unit(self.ik.threshold),
            "ik.threshold",
            self.ik.threshold,
            "must be in [0, 1]",
        )?;
        check(
            (0.01..=1.0).contains(&self.ik.max_expected_error_m),
            "ik.max_expected_error_m",
            self.ik.max_expected_error_m,
            "must be in [0.01, 1] (metres)",
        )?;
        check(
            unit(p.min_detection_confidence),
            "pose.min_detection_confidence",
            p.min_detection_confidence,
            "must be in [0, 1]",
        )?;
        check(
            unit(p.min_presence_confidence),
            "pose.min_presence_confidence",
            p.min_presence_confidence,
            "must be in [0, 1]",
        )?;
        check(
            (1..=16).contains(&p.max_people),
            "pose.max_people",
            p.max_people,
            "must be 1..=16",
        )?;
        check(
            (1..=200_000_000).contains(&p.max_pixels),
            "pose.max_pixels",
            p.max_pixels,
            "must be 1..=200000000",
        )?;
        // An unknown default robot hand would answer every hand request with 404.
        if let Some(name) = &self.hands.robot {
            let known = crate::robot::registry::config_names(&self.robots_dir().join("hands"))
                .unwrap_or_default();
            check(
                known.contains(name),
                "hands.robot",
                name,
                "is not a robot hand in the robots directory's hands/ (GET /v1/robots lists them)",
            )?;
        }
        self.memory.validate(self.pose.max_pixels)?;
        self.validate_security()
    }

    /// The global pool to create, if the config asks for one.
    pub fn global_pool(&self) -> Option<crate::runtime::library::GlobalPool> {
        let r = &self.runtime;
        (r.thread_pool == ThreadPool::Global).then_some(crate::runtime::library::GlobalPool {
            intra_threads: r.intra_threads,
            spinning: r.spinning,
        })
    }

    /// The inference deadline for a request arriving now.
    pub fn request_timeout(&self) -> Duration {
        Duration::from_millis(self.server.request_timeout_ms)
    }

    /// The models directory: configured, else `./models`, else next to the binary, else the
    /// source tree's `models/`.
    pub fn models_dir(&self) -> PathBuf {
        find_dir(self.runtime.models_dir.as_deref(), "models", |d| {
            d.join("manifest.json").is_file()
        })
    }

    /// The robots directory, found the same way.
    pub fn robots_dir(&self) -> PathBuf {
        find_dir(self.robots.dir.as_deref(), "robots", |d| {
            d.join("ur5e.urdf").is_file()
        })
    }
}

/// Replaces the values of keys that name secrets (`password`, `secret`, `token`, `key`,
/// `credential`), recursively.
pub fn redact(value: serde_json::Value) -> serde_json::Value {
    use serde_json::Value;
    const SECRET: [&str; 5] = ["password", "secret", "token", "key", "credential"];
    match value {
        Value::Object(map) => Value::Object(
            map.into_iter()
                .map(|(k, v)| {
                    let lower = k.to_ascii_lowercase();
                    if SECRET.iter().any(|s| lower.contains(s)) && !v.is_null() {
                        (k, Value::String("<redacted>".to_string()))
                    } else {
                        (k, redact(v))
                    }
                })
                .collect(),
        ),
        Value::Array(items) => Value::Array(items.into_iter().map(redact).collect()),
        other => other,
    }
}

/// A configured directory, else the first of `./<name>`, `<exe>/<name>`,
/// `<exe>/../share/posebridge/<name>` and the source tree's `<name>` that `ok` accepts.
fn find_dir(configured: Option<&Path>, name: &str, ok: impl Fn(&Path) -> bool) -> PathBuf {
    if let Some(dir) = configured {
        return dir.to_path_buf();
    }
    let mut candidates = vec![PathBuf::from(name)];
    if let Some(exe_dir) = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
    {
        candidates.push(exe_dir.join(name));
        candidates.push(exe_dir.join("../share/posebridge").join(name));
    }
    candidates.push(Path::new(env!("CARGO_MANIFEST_DIR")).join(name));
    candidates
        .iter()
        .find(|d| ok(d))
        .cloned()
        .unwrap_or_else(|| candidates.remove(0))
}

/// Memory: the container's limit, and what decoding may use of it (the rest is the
/// process's own: models, runtime arenas, request bodies, stacks).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MemoryConfig {
    /// The memory limit the process runs under, in MiB: keep it equal to the container's
    /// (`deploy/k8s/*-deployment.yaml` `limits.memory`, `deploy/compose.yaml` `mem_limit`).
    pub limit_mib: u64,
    /// What the process needs besides decoded frames, in MiB: measured 241 MiB ready
    /// with the default workers, plus request bodies (`server.max_in_flight` x
    /// `server.max_body_bytes` = 256 MiB at the defaults); docs/reliability.md.
    pub reserved_mib: u64,
}

impl Default for MemoryConfig {
    fn default() -> Self {
        Self {
            limit_mib: 1024,
            reserved_mib: 512,
        }
    }
}

/// Bytes a pixel may hold at a decode's peak: RGB out (3), progressive coefficients of
/// four components (8), and an oriented copy (3).
pub const WORST_DECODE_BYTES_PER_PIXEL: u64 = 14;

impl MemoryConfig {
    /// The process-wide budget for decoded frames, in bytes.
    ///
    /// ```
    /// let m = posebridge::config::MemoryConfig::default();
    /// assert_eq!(m.decode_budget_bytes(), 512 << 20);
    /// ```
    pub fn decode_budget_bytes(&self) -> u64 {
        self.limit_mib.saturating_sub(self.reserved_mib) << 20
    }

    /// The budget must hold the largest frame `max_pixels` lets in, or that frame could
    /// never be decoded.
    ///
    /// ```
    /// use posebridge::config::MemoryConfig;
    /// let m = MemoryConfig { limit_mib: 1024, reserved_mib: 512 };
    /// assert!(m.validate(16_000_000).is_ok()); // 224 MB worst case fits 512 MiB
    /// assert!(m.validate(40_000_000).is_err()); // 560 MB does not
    /// assert!(MemoryConfig { limit_mib: 512, reserved_mib: 512 }.validate(1).is_err());
    /// ```
    pub fn validate(&self, max_pixels: u64) -> Result<(), ConfigError> {
        check(
            self.limit_mib > self.reserved_mib,
            "memory.limit_mib",
            self.limit_mib,
            "must exceed memory.reserved_mib",
        )?;
        check(
            self.decode_budget_bytes() >= max_pixels.saturating_mul(WORST_DECODE_BYTES_PER_PIXEL),
            "memory.limit_mib",
            self.limit_mib,
            "leaves a decode budget (limit_mib - reserved_mib) too small for one frame of pose.max_pixels at 14 bytes a pixel",
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_overrides_defaults_and_rejects_unknown_fields() {
        let c: Config = toml::from_str("[batching]\nmax_batch = 8\n").unwrap();
        assert_eq!(c.batching.max_batch, 8);
        assert_eq!(
            c.batching.queue_capacity,
            BatchingConfig::default().queue_capacity
        );
        assert!(toml::from_str::<Config>("[batching]\nmax_bach = 8\n").is_err());
    }

    #[test]
    fn bounds_name_their_field() {
        let mut c = Config::default();
        c.pose.min_detection_confidence = f32::NAN;
        let err = c.validate().unwrap_err();
        assert!(
            err.to_string()
                .starts_with("pose.min_detection_confidence = NaN"),
            "{err}"
        );
    }

    /// The README's configuration block is the effective default configuration, value
    /// for value (its commented-out keys have no default).
    #[test]
    fn the_readme_toml_block_is_the_default_configuration() {
        let readme = include_str!("../../README.md");
        let block = readme
            .split("```toml\n")
            .nth(1)
            .and_then(|rest| rest.split("```").next())
            .expect("README has a ```toml block");
        let documented: toml::Value = toml::from_str(block).unwrap();
        let parsed: Config = toml::from_str(block).unwrap();
        assert_eq!(parsed, Config::default());
        // Every default the code has is written in the README, not just parsed to it.
        let defaults = toml::Value::try_from(Config::default()).unwrap();
        let (toml::Value::Table(doc), toml::Value::Table(def)) = (&documented, &defaults) else {
            panic!("tables")
        };
        for (section, values) in def {
            let toml::Value::Table(values) = values else {
                continue;
            };
            for key in values.keys() {
                assert!(
                    doc.get(section).and_then(|s| s.get(key)).is_some(),
                    "README's [{section}] lacks {key}"
                );
            }
        }
    }

    #[test]
    fn zero_in_flight_and_an_unknown_hand_robot_are_refused_by_name() {
        let mut c = Config::default();
        c.server.max_in_flight = 0;
        let err = c.validate().unwrap_err().to_string();
        assert!(err.starts_with("server.max_in_flight = 0"), "{err}");
        c.server.max_in_flight = 1;
        assert!(c.validate().is_ok(), "1 is the inclusive bound");
        c.hands.robot = Some("hand13".to_string());
        let err = c.validate().unwrap_err().to_string();
        assert!(err.starts_with("hands.robot = hand13"), "{err}");
        c.hands.robot = Some("hand12".to_string());
        assert!(c.validate().is_ok(), "the shipped robot hand is known");
    }
}
