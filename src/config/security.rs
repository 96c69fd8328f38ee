//! `[auth]` and `[tls]`, and the rules that keep a listener from serving the network
//! without keys (docs/security.md).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use super::{check, Config, ConfigError};

/// How requests are authenticated (`[auth]`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AuthConfig {
    /// `keys` (default): every request needs a key from `keys_file`; without a keys file
    /// the service only listens on loopback. `none`: no authentication anywhere.
    pub mode: AuthMode,
    /// The keys file written by `posebridge keys create` (reloaded when it changes).
    pub keys_file: Option<PathBuf>,
}

/// See [`AuthConfig::mode`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AuthMode {
    #[default]
    Keys,
    None,
}

/// TLS on every listener (`[tls]`); plain text when `cert_file` is unset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TlsConfig {
    /// PEM certificate chain.
    pub cert_file: Option<PathBuf>,
    /// PEM private key (PKCS#8, PKCS#1 or SEC1).
    pub key_file: Option<PathBuf>,
    /// PEM CA bundle: when set, client certificates are verified against it (mTLS).
    pub client_ca_file: Option<PathBuf>,
    /// With `client_ca_file`: also accept clients without a certificate (they then need
    /// a token; probes that cannot present one still reach `/healthz` and `/readyz`).
    /// A certificate that is presented must still verify.
    pub client_cert_optional: bool,
    /// How often the files are checked for changes (certificates reload without restart).
    pub reload_interval_ms: u64,
}

impl Default for TlsConfig {
    fn default() -> Self {
        Self {
            cert_file: None,
            key_file: None,
            client_ca_file: None,
            client_cert_optional: false,
            reload_interval_ms: 2_000,
        }
    }
}

impl Config {
    /// The `[auth]` and `[tls]` rules: no non-loopback listener without keys (unless
    /// `auth.mode = "none"`), TLS files in pairs, timeouts and limits in range.
    pub(super) fn validate_security(&self) -> Result<(), ConfigError> {
        let s = &self.server;
        if self.auth.mode == AuthMode::Keys && self.auth.keys_file.is_none() {
            let listeners = [
                ("server.http_addr", Some(s.http_addr)),
                ("server.grpc_addr", Some(s.grpc_addr)),
                ("server.teleop_addr", Some(s.teleop_addr)),
                ("server.metrics_addr", s.metrics_addr),
            ];
            for (field, addr) in listeners {
                if let Some(addr) = addr.filter(|a| !a.ip().is_loopback()) {
                    return Err(ConfigError::Unauthenticated { field, addr });
                }
            }
        }
        let t = &self.tls;
        check(
            t.cert_file.is_some() == t.key_file.is_some(),
            "tls.cert_file",
            format!("{:?}", t.cert_file),
            "tls.cert_file and tls.key_file go together",
        )?;
        check(
            t.client_ca_file.is_none() || t.cert_file.is_some(),
            "tls.client_ca_file",
            format!("{:?}", t.client_ca_file),
            "mutual TLS needs tls.cert_file and tls.key_file",
        )?;
        check(
            (100..=60_000).contains(&t.reload_interval_ms),
            "tls.reload_interval_ms",
            t.reload_interval_ms,
            "must be 100..=60000",
        )?;
        check(
            (100..=300_000).contains(&s.header_read_timeout_ms),
            "server.header_read_timeout_ms",
            s.header_read_timeout_ms,
            "must be 100..=300000",
        )?;
        check(
            s.body_grace_ms <= 300_000,
            "server.body_grace_ms",
            s.body_grace_ms,
            "must be at most 300000",
        )?;
        check(
            s.body_min_bytes_per_s >= 1,
            "server.body_min_bytes_per_s",
            s.body_min_bytes_per_s,
            "must be at least 1",
        )?;
        check(
            (100..=3_600_000).contains(&s.idle_timeout_ms),
            "server.idle_timeout_ms",
            s.idle_timeout_ms,
            "must be 100..=3600000",
        )?;
        check(
            (100..=3_600_000).contains(&s.http2_keepalive_interval_ms),
            "server.http2_keepalive_interval_ms",
            s.http2_keepalive_interval_ms,
            "must be 100..=3600000",
        )?;
        check(
            (100..=300_000).contains(&s.http2_keepalive_timeout_ms),
            "server.http2_keepalive_timeout_ms",
            s.http2_keepalive_timeout_ms,
            "must be 100..=300000",
        )?;
        check(
            s.max_requests_per_client >= 1,
            "server.max_requests_per_client",
            s.max_requests_per_client,
            "must be at least 1",
        )?;
        check(
            s.max_connections_per_client >= 1,
            "server.max_connections_per_client",
            s.max_connections_per_client,
            "must be at least 1",
        )?;
        check(
            (1..=1_000_000).contains(&s.max_connections),
            "server.max_connections",
            s.max_connections,
            "must be 1..=1000000",
        )
    }
}
