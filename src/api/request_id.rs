//! Request ids: every HTTP and gRPC request gets one. A client's own `x-request-id` is
//! kept if it is sane, otherwise one is made. It is echoed in the response and recorded
//! on the request's tracing span, so every log line of the request carries it.

use axum::http::HeaderMap;

/// The header.
pub const HEADER: &str = "x-request-id";

/// A new id: a UUID v7 (a millisecond timestamp, then 74 random bits), so ids sort by time
/// and reveal nothing of the request volume, unlike a counter.
///
/// ```
/// let (a, b) = (posebridge::api::request_id::new_id(), posebridge::api::request_id::new_id());
/// assert_ne!(a, b);
/// assert_eq!(a.len(), 36);
/// assert_eq!(&a[14..15], "7"); // the version digit
/// assert!(posebridge::api::request_id::acceptable(&a));
/// ```
pub fn new_id() -> String {
    uuid::Uuid::now_v7().to_string()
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
