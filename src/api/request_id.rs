//! Request ids: every HTTP and gRPC request gets one. A client's own `x-request-id` is
//! kept if it is sane, otherwise one is made. It is echoed in the response and recorded
//! on the request's tracing span, so every log line of the request carries it.

use std::sync::atomic::{AtomicU64, Ordering};

use axum::http::HeaderMap;

/// The header.
pub const HEADER: &str = "x-request-id";

static NEXT: AtomicU64 = AtomicU64::new(1);

/// A new id: 8 hex digits of the process start time, then a sequence number, so ids are
/// unique within and (almost surely) across process lifetimes.
pub fn new_id() -> String {
    static START: std::sync::OnceLock<u64> = std::sync::OnceLock::new();
    let start = *START.get_or_init(|| {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_micros() as u64)
            .unwrap_or(0)
    });
    format!(
        "{:08x}-{:x}",
        start as u32,
        NEXT.fetch_add(1, Ordering::Relaxed)
    )
}

/// Whether a client-supplied id is kept: 1–128 visible ASCII characters.
///
/// ```
/// use posebridge::api::request_id::acceptable;
/// assert!(acceptable("abc-123"));
/// assert!(acceptable(&"x".repeat(128)));
/// assert!(!acceptable(&"x".repeat(129)));
/// assert!(!acceptable("") && !acceptable("has space"));
/// ```
pub fn acceptable(id: &str) -> bool {
    (1..=128).contains(&id.len()) && id.bytes().all(|b| b.is_ascii_graphic())
}

/// The request's id if it is acceptable.
pub fn of(headers: &HeaderMap) -> Option<&str> {
    headers
        .get(HEADER)
        .and_then(|v| v.to_str().ok())
        .filter(|id| acceptable(id))
}
