//! Per-key request rate and concurrency, per-key teleop sessions, and per-client-address
//! concurrency. Each grant is an RAII permit; dropping it gives the slot back.

use std::collections::HashMap;
use std::hash::Hash;
use std::net::IpAddr;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use super::keys::KeyLimits;

/// Why a limit refused a request.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum LimitError {
    #[error(
        "key {key_id:?} is limited to {rate_per_s} requests per second; retry in {retry_after_s} s"
    )]
    Rate {
        key_id: String,
        rate_per_s: f64,
        retry_after_s: u64,
    },
    #[error("key {key_id:?} is limited to {limit} concurrent requests")]
    KeyConcurrency { key_id: String, limit: usize },
    #[error("key {key_id:?} is limited to {limit} open teleop sessions")]
    KeySessions { key_id: String, limit: usize },
    #[error("client {client} is limited to {limit} concurrent requests")]
    ClientConcurrency { client: IpAddr, limit: usize },
}

impl LimitError {
    /// Seconds a client should wait before retrying.
    pub fn retry_after_s(&self) -> u64 {
        match self {
            LimitError::Rate { retry_after_s, .. } => *retry_after_s,
            LimitError::KeyConcurrency { .. }
            | LimitError::KeySessions { .. }
            | LimitError::ClientConcurrency { .. } => 1,
        }
    }
}

/// A token bucket: `rate` tokens per second, at most `burst` stored.
#[derive(Debug)]
struct Bucket {
    tokens: f64,
    last: Instant,
}

/// Counters of things in progress per name (a key id or a client address).
#[derive(Debug)]
struct Counts<K: Eq + Hash + Clone> {
    inner: Mutex<HashMap<K, usize>>,
}

impl<K: Eq + Hash + Clone> Default for Counts<K> {
    fn default() -> Self {
        Self {
            inner: Mutex::new(HashMap::new()),
        }
    }
}

impl<K: Eq + Hash + Clone + Send + 'static> Counts<K> {
    /// Takes a slot of `key` if fewer than `limit` are taken.
    fn try_take(self: &Arc<Self>, key: &K, limit: usize) -> Option<Permit> {
        let mut map = self.inner.lock().unwrap_or_else(PoisonError::into_inner);
        let n = map.entry(key.clone()).or_insert(0);
        if *n >= limit {
            return None;
        }
        *n += 1;
        let (counts, key) = (self.clone(), key.clone());
        Some(Permit(Some(Box::new(move || counts.give_back(&key)))))
    }

    fn give_back(&self, key: &K) {
        let mut map = self.inner.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(n) = map.get_mut(key) {
            *n = n.saturating_sub(1);
            if *n == 0 {
                // An idle name costs no memory, so address churn cannot grow the map.
                map.remove(key);
            }
        }
    }

    fn current(&self, key: &K) -> usize {
        let map = self.inner.lock().unwrap_or_else(PoisonError::into_inner);
        map.get(key).copied().unwrap_or(0)
    }
}

/// A taken slot; dropping it frees the slot.
#[must_use = "the slot is freed when the permit is dropped"]
pub struct Permit(Option<Box<dyn FnOnce() + Send>>);

impl Permit {
    /// A permit that frees nothing (for unlimited keys).
    pub fn none() -> Self {
        Permit(None)
    }
}

impl Drop for Permit {
    fn drop(&mut self) {
        if let Some(f) = self.0.take() {
            f();
        }
    }
}

impl std::fmt::Debug for Permit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Permit")
    }
}

/// Per-key limits, shared by all transports.
#[derive(Debug, Default)]
pub struct KeyLimiter {
    buckets: Mutex<HashMap<String, Bucket>>,
    requests: Arc<Counts<String>>,
    sessions: Arc<Counts<String>>,
}

impl KeyLimiter {
    /// Admits one request of `key_id`: a token from its bucket, then a concurrency slot.
    pub fn request(&self, key_id: &str, limits: &KeyLimits) -> Result<Permit, LimitError> {
        self.request_at(key_id, limits, Instant::now())
    }

    fn request_at(
        &self,
        key_id: &str,
        limits: &KeyLimits,
        now: Instant,
    ) -> Result<Permit, LimitError> {
        if let Some(rate) = limits.rate_per_s {
            let burst = f64::from(limits.burst.unwrap_or(rate.ceil().max(1.0) as u32));
            let mut buckets = self.buckets.lock().unwrap_or_else(PoisonError::into_inner);
            let bucket = buckets.entry(key_id.to_string()).or_insert(Bucket {
                tokens: burst,
                last: now,
            });
            let elapsed = now.saturating_duration_since(bucket.last).as_secs_f64();
            bucket.tokens = (bucket.tokens + elapsed * rate).min(burst);
            bucket.last = now;
            if bucket.tokens < 1.0 {
                let wait = Duration::from_secs_f64((1.0 - bucket.tokens) / rate);
                return Err(LimitError::Rate {
                    key_id: key_id.to_string(),
                    rate_per_s: rate,
                    retry_after_s: wait.as_secs_f64().ceil().max(1.0) as u64,
                });
            }
            bucket.tokens -= 1.0;
        }
        match limits.max_concurrent {
            None => Ok(Permit::none()),
            Some(limit) => self
                .requests
                .try_take(&key_id.to_string(), limit)
                .ok_or_else(|| LimitError::KeyConcurrency {
                    key_id: key_id.to_string(),
                    limit,
                }),
        }
    }

    /// Opens one teleop session of `key_id`.
    pub fn session(&self, key_id: &str, limits: &KeyLimits) -> Result<Permit, LimitError> {
        match limits.max_sessions {
            None => Ok(Permit::none()),
            Some(limit) => self
                .sessions
                .try_take(&key_id.to_string(), limit)
                .ok_or_else(|| LimitError::KeySessions {
                    key_id: key_id.to_string(),
                    limit,
                }),
        }
    }
}

/// Requests in progress per client address.
#[derive(Debug)]
pub struct ClientLimiter {
    limit: usize,
    counts: Arc<Counts<IpAddr>>,
}

impl ClientLimiter {
    /// At most `limit` requests of one address at once.
    pub fn new(limit: usize) -> Self {
        Self {
            limit,
            counts: Arc::default(),
        }
    }

    /// Takes a slot of `client`.
    ///
    /// ```
    /// use posebridge::auth::limits::ClientLimiter;
    /// let limiter = ClientLimiter::new(1);
    /// let ip = "10.0.0.1".parse().unwrap();
    /// let first = limiter.acquire(ip).unwrap();
    /// assert!(limiter.acquire(ip).is_err()); // at the limit
    /// assert!(limiter.acquire("10.0.0.2".parse().unwrap()).is_ok()); // others unaffected
    /// drop(first);
    /// assert!(limiter.acquire(ip).is_ok()); // freed
    /// ```
    pub fn acquire(&self, client: IpAddr) -> Result<Permit, LimitError> {
        self.counts
            .try_take(&client, self.limit)
            .ok_or(LimitError::ClientConcurrency {
                client,
                limit: self.limit,
            })
    }

    /// Requests of `client` in progress.
    pub fn current(&self, client: IpAddr) -> usize {
        self.counts.current(&client)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits(rate: Option<f64>, burst: Option<u32>, conc: Option<usize>) -> KeyLimits {
        KeyLimits {
            rate_per_s: rate,
            burst,
            max_concurrent: conc,
            max_sessions: Some(1),
        }
    }

    #[test]
    fn the_bucket_allows_its_burst_then_refills_at_the_rate() {
        let l = KeyLimiter::default();
        let k = limits(Some(2.0), Some(3), None);
        let t0 = Instant::now();
        for _ in 0..3 {
            let _ = l.request_at("a", &k, t0).unwrap();
        }
        let e = l.request_at("a", &k, t0).unwrap_err();
        assert_eq!(e.retry_after_s(), 1);
        assert!(e.to_string().contains("2 requests per second"), "{e}");
        // Another key has its own bucket.
        let _ = l.request_at("b", &k, t0).unwrap();
        // 0.5 s at 2/s is one token, not two.
        let t1 = t0 + Duration::from_millis(500);
        let _ = l.request_at("a", &k, t1).unwrap();
        assert!(l.request_at("a", &k, t1).is_err());
        // A long pause refills only up to the burst.
        let t2 = t1 + Duration::from_secs(60);
        for _ in 0..3 {
            let _ = l.request_at("a", &k, t2).unwrap();
        }
        assert!(l.request_at("a", &k, t2).is_err());
    }

    #[test]
    fn slow_rates_ask_for_a_longer_wait() {
        let l = KeyLimiter::default();
        let k = limits(Some(0.1), None, None);
        let t0 = Instant::now();
        let _ = l.request_at("a", &k, t0).unwrap();
        assert_eq!(l.request_at("a", &k, t0).unwrap_err().retry_after_s(), 10);
    }

    #[test]
    fn concurrency_and_sessions_are_counted_until_dropped() {
        let l = KeyLimiter::default();
        let k = limits(None, None, Some(2));
        let a = l.request("a", &k).unwrap();
        let _b = l.request("a", &k).unwrap();
        assert!(matches!(
            l.request("a", &k),
            Err(LimitError::KeyConcurrency { limit: 2, .. })
        ));
        drop(a);
        let _c = l.request("a", &k).unwrap();
        let s = l.session("a", &k).unwrap();
        assert!(l.session("a", &k).is_err());
        drop(s);
        let _s = l.session("a", &k).unwrap();
        // No limits configured: always granted.
        let open = KeyLimits::default();
        let _many: Vec<_> = (0..100).map(|_| l.request("u", &open).unwrap()).collect();
    }

    #[test]
    fn idle_addresses_are_forgotten() {
        let l = ClientLimiter::new(4);
        let ip: IpAddr = "192.0.2.1".parse().unwrap();
        let p = l.acquire(ip).unwrap();
        assert_eq!(l.current(ip), 1);
        drop(p);
        assert_eq!(l.current(ip), 0);
        assert!(l.counts.inner.lock().unwrap().is_empty());
    }
}
