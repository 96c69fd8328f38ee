//! The service configuration: one typed struct with defaults that run out of the box,
//! optionally read from a TOML file, overridden by command-line flags and environment
//! variables, and validated in one place.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::{Deserialize, Serialize};

mod cluster;
mod memory;
mod sections;
mod security;
pub use memory::{MemoryConfig, WORST_DECODE_BYTES_PER_PIXEL};
pub use sections::*;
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
    pub cluster: ClusterConfig,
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
        check(
            r.teleop_threads <= 256,
            "runtime.teleop_threads",
            r.teleop_threads,
            "must be 0..=256 (0: no teleop lane)",
        )?;
        check(
            (1..=1024).contains(&r.teleop_lane_streams),
            "runtime.teleop_lane_streams",
            r.teleop_lane_streams,
            "must be 1..=1024",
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
        let c = &self.cluster;
        check(
            (1..=1024).contains(&c.replicas),
            "cluster.replicas",
            c.replicas,
            "must be 1..=1024",
        )?;
        // An ordinal outside the cluster would own no robot (or, unchecked, another's).
        check(
            c.ordinal < c.replicas,
            "cluster.ordinal",
            c.ordinal,
            "must be 0..cluster.replicas",
        )?;
        self.validate_peers()?;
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

    #[test]
    fn the_cluster_s_ordinal_must_be_one_of_its_replicas() {
        let mut c = Config::default();
        c.cluster.replicas = 2;
        c.cluster.peer_url = Some("http://teleop-{ordinal}:50051".into());
        c.cluster.ordinal = 2;
        let err = c.validate().unwrap_err().to_string();
        assert!(err.starts_with("cluster.ordinal = 2"), "{err}");
        c.cluster.ordinal = 1;
        assert!(c.validate().is_ok(), "the last ordinal is replicas - 1");
        c.cluster.replicas = 0;
        let err = c.validate().unwrap_err().to_string();
        assert!(err.starts_with("cluster.replicas = 0"), "{err}");
    }
}
