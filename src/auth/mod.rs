//! Who may do what: API keys with scopes, verified per request, per-key and per-client
//! limits, and the audit log. The transports call [`Auth::authenticate`] with the
//! credential they received and check scopes on the [`Principal`] it returns; they map
//! [`AuthError`] to 401/403/429 (REST) or UNAUTHENTICATED/PERMISSION_DENIED/
//! RESOURCE_EXHAUSTED (gRPC) in their error maps.

pub mod audit;
pub mod cli;
pub mod keys;
pub mod limits;
pub mod scope;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, RwLock};
use std::time::SystemTime;

use prometheus::{IntCounterVec, Opts, Registry};

use crate::config::{AuthConfig, AuthMode};
use keys::{Key, KeyStore, KeysError, Refusal};
use limits::{KeyLimiter, LimitError, Permit};
pub use scope::Scope;

/// Why a request was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AuthError {
    #[error("missing credential: send `Authorization: Bearer TOKEN` (keys are made with `posebridge keys create`)")]
    Missing,
    #[error("malformed credential: expected `Bearer pb.<key id>.<secret>`")]
    Malformed,
    #[error("invalid credential: unknown key or wrong secret")]
    Invalid { reason: Refusal },
    #[error("key {key_id:?} lacks the scope {scope}")]
    Forbidden { key_id: String, scope: Scope },
    #[error(transparent)]
    Limited(#[from] LimitError),
}

impl AuthError {
    /// Every `reason` label of the refusal counter, in the order of [`AuthError::reason`].
    pub const REASONS: &'static [&'static str] = &[
        "missing",
        "malformed",
        "unknown_key",
        "bad_secret",
        "forbidden",
        "rate",
        "key_concurrency",
        "key_sessions",
        "client_concurrency",
    ];

    /// The metrics label of this refusal (never the key or secret).
    pub fn reason(&self) -> &'static str {
        let i = match self {
            AuthError::Missing => 0,
            AuthError::Malformed => 1,
            AuthError::Invalid {
                reason: Refusal::Malformed,
            } => 1,
            AuthError::Invalid {
                reason: Refusal::UnknownKey,
            } => 2,
            AuthError::Invalid {
                reason: Refusal::BadSecret,
            } => 3,
            AuthError::Forbidden { .. } => 4,
            AuthError::Limited(LimitError::Rate { .. }) => 5,
            AuthError::Limited(LimitError::KeyConcurrency { .. }) => 6,
            AuthError::Limited(LimitError::KeySessions { .. }) => 7,
            AuthError::Limited(LimitError::ClientConcurrency { .. }) => 8,
        };
        Self::REASONS[i]
    }

    /// The stable `kind` of the error body.
    pub fn kind(&self) -> &'static str {
        match self {
            AuthError::Missing | AuthError::Malformed | AuthError::Invalid { .. } => {
                "unauthenticated"
            }
            AuthError::Forbidden { .. } => "forbidden",
            AuthError::Limited(LimitError::Rate { .. }) => "rate_limited",
            AuthError::Limited(LimitError::KeyConcurrency { .. })
            | AuthError::Limited(LimitError::KeySessions { .. })
            | AuthError::Limited(LimitError::ClientConcurrency { .. }) => "concurrency_limited",
        }
    }
}

/// Which transport a request came by (a metrics label).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Transport {
    Http,
    Grpc,
    Teleop,
}

impl Transport {
    pub const ALL: [Transport; 3] = [Transport::Http, Transport::Grpc, Transport::Teleop];

    pub fn as_str(self) -> &'static str {
        match self {
            Transport::Http => "http",
            Transport::Grpc => "grpc",
            Transport::Teleop => "teleop",
        }
    }
}

/// Who is on the other end of a connection (the listeners put it in every request's
/// extensions; the transports authenticate with it).
#[derive(Clone, Debug)]
pub struct PeerInfo {
    pub addr: SocketAddr,
    /// The subject CN of the client certificate, verified against `tls.client_ca_file`.
    pub cert_cn: Option<String>,
    /// Whether the connection is TLS.
    pub tls: bool,
}

/// What every principal shares: limits and counters.
#[derive(Debug)]
struct Shared {
    limiter: KeyLimiter,
    refusals: IntCounterVec,
}

/// The authenticator: the mode, the keys (reloaded when the file changes) and limits.
#[derive(Debug)]
pub struct Auth {
    mode: Mode,
    keys: RwLock<Arc<KeyStore>>,
    keys_file: Option<PathBuf>,
    loaded_at: RwLock<Option<SystemTime>>,
    shared: Arc<Shared>,
}

/// How requests are authenticated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Every request needs a key.
    Keys,
    /// No authentication: explicitly (`auth.mode = "none"`) or because no keys file is
    /// configured and every listener is on loopback.
    Open,
}

impl Auth {
    /// The authenticator for `config`, counting refusals in `registry`.
    pub fn new(config: &AuthConfig, registry: &Registry) -> Result<Self, KeysError> {
        let (mode, store, file) = match (config.mode, &config.keys_file) {
            (AuthMode::None, _) | (AuthMode::Keys, None) => (Mode::Open, KeyStore::default(), None),
            (AuthMode::Keys, Some(path)) => (Mode::Keys, KeyStore::load(path)?, Some(path.clone())),
        };
        let refusals = IntCounterVec::new(
            Opts::new(
                "posebridge_auth_refusals_total",
                "Requests refused by authentication, authorization or per-key/per-client limits, by transport and reason.",
            ),
            &["transport", "reason"],
        )
        .map_err(|e| KeysError::Random(e.to_string()))?;
        for t in Transport::ALL {
            for r in AuthError::REASONS {
                refusals.with_label_values(&[t.as_str(), r]);
            }
        }
        // A registry shared by two `Auth`s (tests) keeps the first registration.
        let _ = registry.register(Box::new(refusals.clone()));
        let loaded_at = file.as_deref().and_then(modified);
        Ok(Self {
            mode,
            keys: RwLock::new(Arc::new(store)),
            keys_file: file,
            loaded_at: RwLock::new(loaded_at),
            shared: Arc::new(Shared {
                limiter: KeyLimiter::default(),
                refusals,
            }),
        })
    }

    /// No authentication at all (unit tests, `auth.mode = "none"`).
    pub fn open() -> Result<Self, KeysError> {
        let config = AuthConfig {
            mode: AuthMode::None,
            ..AuthConfig::default()
        };
        Self::new(&config, &Registry::new())
    }

    /// The mode in force.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Reloads the keys file if it changed since it was read (a bad file keeps the old
    /// keys and is logged). Returns whether new keys were loaded.
    pub fn reload_if_changed(&self) -> bool {
        let Some(path) = &self.keys_file else {
            return false;
        };
        let now = modified(path);
        let before = *self.loaded_at.read().unwrap_or_else(|e| e.into_inner());
        if now == before {
            return false;
        }
        *self.loaded_at.write().unwrap_or_else(|e| e.into_inner()) = now;
        match KeyStore::load(path) {
            Ok(store) => {
                tracing::info!(keys = store.len(), file = %path.display(), "keys reloaded");
                *self.keys.write().unwrap_or_else(|e| e.into_inner()) = Arc::new(store);
                true
            }
            Err(e) => {
                tracing::error!(error = %e, "keys file not reloaded; keeping the previous keys");
                false
            }
        }
    }

    /// The principal behind a request: its `Authorization` header value (if any), the
    /// common name of its verified client certificate (if any) and its address.
    pub fn authenticate(
        &self,
        authorization: Option<&[u8]>,
        cert_cn: Option<&str>,
        client: Option<SocketAddr>,
        transport: Transport,
    ) -> Result<Principal, AuthError> {
        let principal = |key: Option<Arc<Key>>| Principal {
            key,
            client,
            transport,
            shared: self.shared.clone(),
        };
        if self.mode == Mode::Open {
            return Ok(principal(None));
        }
        let store = self.keys.read().unwrap_or_else(|e| e.into_inner()).clone();
        let result = match (authorization, cert_cn) {
            (Some(value), _) => bearer(value).ok_or(AuthError::Malformed).and_then(|token| {
                store
                    .verify(token)
                    .cloned()
                    .map_err(|reason| AuthError::Invalid { reason })
            }),
            (None, Some(cn)) => store.by_cert_cn(cn).cloned().ok_or(AuthError::Missing),
            (None, None) => Err(AuthError::Missing),
        };
        match result {
            Ok(key) => Ok(principal(Some(key))),
            Err(e) => Err(self.shared.refuse(e, transport, None, client)),
        }
    }
}

impl Shared {
    /// Counts and audits a refusal, and hands it back.
    fn refuse(
        &self,
        e: AuthError,
        transport: Transport,
        key_id: Option<&str>,
        client: Option<SocketAddr>,
    ) -> AuthError {
        self.refusals
            .with_label_values(&[transport.as_str(), e.reason()])
            .inc();
        if !matches!(e, AuthError::Limited(_)) {
            audit::record(audit::Event::Refused, key_id, client, None, e.reason());
        }
        e
    }
}

fn modified(path: &std::path::Path) -> Option<SystemTime> {
    std::fs::metadata(path).and_then(|m| m.modified()).ok()
}

/// The token of a `Bearer TOKEN` header value (scheme case-insensitive).
///
/// ```
/// use posebridge::auth::bearer;
/// assert_eq!(bearer(b"Bearer abc"), Some("abc"));
/// assert_eq!(bearer(b"bearer  abc "), Some("abc"));
/// assert_eq!(bearer(b"Basic abc"), None);
/// assert_eq!(bearer(b"Bearer "), None);
/// ```
pub fn bearer(value: &[u8]) -> Option<&str> {
    let value = std::str::from_utf8(value).ok()?.trim();
    let (scheme, token) = value.split_once(' ')?;
    let token = token.trim();
    (scheme.eq_ignore_ascii_case("bearer") && !token.is_empty()).then_some(token)
}

/// Who is asking: a key (or nobody, when authentication is off), from where, by which
/// transport. Transports put it in the request's extensions; handlers check scopes on it.
#[derive(Clone, Debug)]
pub struct Principal {
    key: Option<Arc<Key>>,
    client: Option<SocketAddr>,
    transport: Transport,
    shared: Arc<Shared>,
}

impl Principal {
    /// The key's id, or `None` when authentication is off.
    pub fn key_id(&self) -> Option<&str> {
        self.key.as_deref().map(|k| k.id.as_str())
    }

    /// The client's address, when known.
    pub fn client(&self) -> Option<SocketAddr> {
        self.client
    }

    /// Whether the principal holds `scope` (always, when authentication is off).
    pub fn allows(&self, scope: &Scope) -> bool {
        match &self.key {
            None => true,
            Some(key) => key.scopes.iter().any(|held| held.grants(scope)),
        }
    }

    /// `Ok` if the principal holds `scope`, else a counted and audited `Forbidden`.
    pub fn require(&self, scope: &Scope) -> Result<(), AuthError> {
        if self.allows(scope) {
            return Ok(());
        }
        let e = AuthError::Forbidden {
            key_id: self.key_id().unwrap_or("-").to_string(),
            scope: scope.clone(),
        };
        Err(self
            .shared
            .refuse(e, self.transport, self.key_id(), self.client))
    }

    /// `Ok` if the principal may hold a control session of `robot`.
    pub fn require_teleop(&self, robot: &str) -> Result<(), AuthError> {
        self.require(&Scope::Teleop(Some(robot.to_string())))
    }

    /// Admits one request against the key's rate and concurrency limits; hold the
    /// permit until the request is answered.
    pub fn admit_request(&self) -> Result<Permit, AuthError> {
        match &self.key {
            None => Ok(Permit::none()),
            Some(key) => self
                .shared
                .limiter
                .request(&key.id, &key.limits)
                .map_err(|e| {
                    self.shared
                        .refuse(e.into(), self.transport, self.key_id(), self.client)
                }),
        }
    }

    /// Opens one teleop session against the key's session limit; hold the permit for the
    /// session's life.
    pub fn admit_session(&self) -> Result<Permit, AuthError> {
        match &self.key {
            None => Ok(Permit::none()),
            Some(key) => self
                .shared
                .limiter
                .session(&key.id, &key.limits)
                .map_err(|e| {
                    self.shared
                        .refuse(e.into(), self.transport, self.key_id(), self.client)
                }),
        }
    }

    /// Whether this principal may release a stop set by key `set_by`: a stop set by
    /// another key (a StopAll, another operator's e-stop) is theirs to release, or an
    /// admin's. The refusal is audited and says why.
    pub fn may_release(&self, set_by: Option<&str>, robot: &str) -> Result<(), String> {
        match set_by.filter(|by| Some(*by) != self.key_id()) {
            Some(by) if !self.allows(&Scope::Admin) => {
                self.audit(audit::Event::Resume, Some(robot), "refused: not admin");
                Err(format!(
                    "resume: the stop was set by key {by:?}; releasing another key's stop needs the admin scope"
                ))
            }
            _ => {
                self.audit(audit::Event::Resume, Some(robot), "requested");
                Ok(())
            }
        }
    }

    /// Writes an audit line for this principal.
    pub fn audit(&self, event: audit::Event, robot: Option<&str>, detail: &str) {
        audit::record(event, self.key_id(), self.client, robot, detail);
    }
}

/// At most 128 bytes of a client-supplied string, for messages and logs.
///
/// ```
/// use posebridge::auth::truncated;
/// assert_eq!(truncated("short"), "short");
/// assert_eq!(truncated(&"é".repeat(100)).len(), 128 + "…".len());
/// ```
pub fn truncated(s: &str) -> String {
    const MAX: usize = 128;
    if s.len() <= MAX {
        return s.to_string();
    }
    let mut end = MAX;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}…", &s[..end])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keyed(records: &[(&str, &[Scope])]) -> (Auth, Vec<String>, tempdir::Dir) {
        let dir = tempdir::Dir::new();
        let path = dir.0.join("keys.toml");
        std::fs::write(&path, "").unwrap();
        let tokens = records
            .iter()
            .map(|(id, scopes)| {
                let (record, token) = keys::new_key(id, scopes).unwrap();
                keys::append(&path, &record).unwrap();
                token
            })
            .collect();
        let config = AuthConfig {
            mode: AuthMode::Keys,
            keys_file: Some(path),
        };
        (Auth::new(&config, &Registry::new()).unwrap(), tokens, dir)
    }

    mod tempdir {
        pub struct Dir(pub std::path::PathBuf);
        impl Dir {
            pub fn new() -> Self {
                use std::sync::atomic::{AtomicU32, Ordering};
                static N: AtomicU32 = AtomicU32::new(0);
                let p = std::env::temp_dir().join(format!(
                    "pb-auth-{}-{}",
                    std::process::id(),
                    N.fetch_add(1, Ordering::Relaxed)
                ));
                std::fs::create_dir_all(&p).unwrap();
                Dir(p)
            }
        }
        impl Drop for Dir {
            fn drop(&mut self) {
                let _ = std::fs::remove_dir_all(&self.0);
            }
        }
    }

    #[test]
    fn tokens_map_to_their_keys_scopes() {
        let so101 = Scope::Teleop(Some("so101".into()));
        let (auth, tokens, _dir) = keyed(&[
            ("op", &[Scope::Infer]),
            ("rc", std::slice::from_ref(&so101)),
        ]);
        let header = |t: &str| format!("Bearer {t}").into_bytes();
        let op = auth
            .authenticate(Some(&header(&tokens[0])), None, None, Transport::Http)
            .unwrap();
        assert_eq!(op.key_id(), Some("op"));
        assert!(op.require(&Scope::Infer).is_ok());
        let e = op.require_teleop("so101").unwrap_err();
        assert_eq!(e.kind(), "forbidden");
        assert!(e.to_string().contains("teleop:so101"), "{e}");
        let rc = auth
            .authenticate(Some(&header(&tokens[1])), None, None, Transport::Teleop)
            .unwrap();
        assert!(rc.require_teleop("so101").is_ok());
        assert!(rc.require_teleop("ur5").is_err());
        assert!(rc.require(&Scope::Infer).is_err());
    }

    #[test]
    fn missing_malformed_and_unknown_credentials_are_unauthenticated_and_counted() {
        let (auth, tokens, _dir) = keyed(&[("op", &[Scope::Infer])]);
        let cases: [(Option<Vec<u8>>, &str); 4] = [
            (None, "missing"),
            (Some(b"Basic Zm9v".to_vec()), "malformed"),
            (
                Some(format!("Bearer {}", tokens[0].replace("pb.op.", "pb.ox.")).into_bytes()),
                "unknown_key",
            ),
            (
                Some(format!("Bearer pb.op.{}", "f".repeat(64)).into_bytes()),
                "bad_secret",
            ),
        ];
        for (header, reason) in cases {
            let e = auth
                .authenticate(header.as_deref(), None, None, Transport::Grpc)
                .unwrap_err();
            assert_eq!((e.kind(), e.reason()), ("unauthenticated", reason));
            let n = auth
                .shared
                .refusals
                .with_label_values(&["grpc", reason])
                .get();
            assert_eq!(n, 1, "{reason}");
        }
    }

    #[test]
    fn open_mode_allows_everything_without_a_credential() {
        let auth = Auth::open().unwrap();
        let p = auth
            .authenticate(None, None, None, Transport::Http)
            .unwrap();
        assert_eq!(p.key_id(), None);
        assert!(p.allows(&Scope::Admin) && p.require_teleop("any").is_ok());
    }

    #[test]
    fn a_certificate_name_maps_to_its_key() {
        let (auth, _tokens, dir) = keyed(&[]);
        let path = dir.0.join("keys.toml");
        std::fs::write(
            &path,
            format!(
                "[[key]]\nid='robot-7'\nscopes=['teleop:so101']\nsecret_sha256='{}'\ncert_cn='robot-7.example'\n",
                "0".repeat(64)
            ),
        )
        .unwrap();
        // Make sure the modification time differs from the first load.
        let later = SystemTime::now() + std::time::Duration::from_secs(5);
        std::fs::File::options()
            .write(true)
            .open(&path)
            .unwrap()
            .set_modified(later)
            .unwrap();
        assert!(auth.reload_if_changed());
        let p = auth
            .authenticate(None, Some("robot-7.example"), None, Transport::Teleop)
            .unwrap();
        assert_eq!(p.key_id(), Some("robot-7"));
        let e = auth
            .authenticate(None, Some("other"), None, Transport::Teleop)
            .unwrap_err();
        assert_eq!(e, AuthError::Missing);
    }
}
