//! `[memory]`: the container's limit and the decode budget derived from it.

use serde::{Deserialize, Serialize};

use super::{check, ConfigError};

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
