//! API keys: the keys file (TOML, one `[[key]]` table per key, holding a SHA-256 of the
//! secret, never the secret), token parsing, constant-time verification and key creation.
//!
//! A token is `pb.<key id>.<64 hex digits of secret>`. The secret is 32 random bytes, so a
//! plain SHA-256 is enough to store it (no password-stretching needed: it cannot be
//! guessed from a dictionary).

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

use super::scope::{valid_name, Scope};

/// Prefix of every token, so leaked tokens are easy to grep for.
pub const TOKEN_PREFIX: &str = "pb.";

/// One key as stored in the keys file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyRecord {
    pub id: String,
    pub scopes: Vec<String>,
    /// Hex SHA-256 of the secret part of the token.
    pub secret_sha256: String,
    /// Requests per second this key may make (token bucket); unlimited when unset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_per_s: Option<f64>,
    /// Requests the bucket holds (default: `max(1, rate_per_s)`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub burst: Option<u32>,
    /// Requests of this key in progress at once; unlimited when unset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_concurrent: Option<usize>,
    /// Teleop sessions of this key open at once; unlimited when unset.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_sessions: Option<usize>,
    /// With mutual TLS: a client certificate whose subject common name is this value
    /// authenticates as this key without a token.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cert_cn: Option<String>,
    /// When the key was made (RFC 3339), for people rotating keys.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub created: Option<String>,
}

/// The keys file's shape.
#[derive(Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct KeysFile {
    #[serde(default)]
    key: Vec<KeyRecord>,
}

/// A loaded, validated key.
#[derive(Clone, Debug)]
pub struct Key {
    pub id: String,
    pub scopes: Vec<Scope>,
    digest: [u8; 32],
    pub limits: KeyLimits,
    pub cert_cn: Option<String>,
}

/// Per-key limits (all optional).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct KeyLimits {
    pub rate_per_s: Option<f64>,
    pub burst: Option<u32>,
    pub max_concurrent: Option<usize>,
    pub max_sessions: Option<usize>,
}

/// Why a keys file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum KeysError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: key {id:?}: {message}")]
    Invalid {
        path: PathBuf,
        id: String,
        message: String,
    },
    #[error("{path}: key id {id:?} already exists")]
    Duplicate { path: PathBuf, id: String },
    #[error("key id {0:?}: use 1-64 of A-Z a-z 0-9 _ -")]
    BadId(String),
    #[error(transparent)]
    Scope(#[from] super::scope::UnknownScope),
    #[error("could not get random bytes: {0}")]
    Random(String),
}

/// The keys in memory, by id.
#[derive(Debug, Default)]
pub struct KeyStore {
    by_id: HashMap<String, Arc<Key>>,
    by_cn: HashMap<String, String>,
}

/// Why a token was refused (the `reason` label of the refusal metric).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refusal {
    /// Not `pb.<id>.<secret>`.
    Malformed,
    /// No key with that id.
    UnknownKey,
    /// The id exists, the secret does not match.
    BadSecret,
}

impl KeyStore {
    /// Reads and validates a keys file.
    pub fn load(path: &Path) -> Result<Self, KeysError> {
        let text = std::fs::read_to_string(path).map_err(|source| KeysError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(path, &text)
    }

    /// Validates the text of a keys file (`path` names it in errors).
    pub fn parse(path: &Path, text: &str) -> Result<Self, KeysError> {
        let file: KeysFile = toml::from_str(text).map_err(|e| KeysError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let mut store = KeyStore::default();
        for r in file.key {
            let invalid = |message: String| KeysError::Invalid {
                path: path.to_path_buf(),
                id: r.id.clone(),
                message,
            };
            if !valid_name(&r.id) {
                return Err(invalid("id: use 1-64 of A-Z a-z 0-9 _ -".into()));
            }
            let scopes = r
                .scopes
                .iter()
                .map(|s| s.parse::<Scope>())
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| invalid(e.to_string()))?;
            let digest = hex::decode(&r.secret_sha256)
                .ok()
                .and_then(|d| <[u8; 32]>::try_from(d).ok())
                .ok_or_else(|| invalid("secret_sha256: expected 64 hex digits".into()))?;
            if let Some(rate) = r.rate_per_s {
                if !(rate.is_finite() && rate > 0.0) {
                    return Err(invalid(format!("rate_per_s: {rate} is not > 0")));
                }
            }
            if r.burst == Some(0) || r.max_concurrent == Some(0) {
                return Err(invalid("burst and max_concurrent must be >= 1".into()));
            }
            if let Some(cn) = &r.cert_cn {
                if store.by_cn.insert(cn.clone(), r.id.clone()).is_some() {
                    return Err(invalid(format!("cert_cn {cn:?} names two keys")));
                }
            }
            let key = Key {
                id: r.id.clone(),
                scopes,
                digest,
                limits: KeyLimits {
                    rate_per_s: r.rate_per_s,
                    burst: r.burst,
                    max_concurrent: r.max_concurrent,
                    max_sessions: r.max_sessions,
                },
                cert_cn: r.cert_cn.clone(),
            };
            if store.by_id.insert(r.id.clone(), Arc::new(key)).is_some() {
                return Err(KeysError::Duplicate {
                    path: path.to_path_buf(),
                    id: r.id,
                });
            }
        }
        Ok(store)
    }

    /// Number of keys.
    pub fn len(&self) -> usize {
        self.by_id.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.by_id.is_empty()
    }

    /// The key a token belongs to. The secret's digest is compared in constant time, and
    /// an unknown id still costs one comparison, so timing tells nothing about secrets.
    pub fn verify(&self, token: &str) -> Result<&Arc<Key>, Refusal> {
        let (id, secret) = split_token(token).ok_or(Refusal::Malformed)?;
        let digest: [u8; 32] = Sha256::digest(secret.as_bytes()).into();
        match self.by_id.get(id) {
            Some(key) if bool::from(key.digest.ct_eq(&digest)) => Ok(key),
            Some(_) => Err(Refusal::BadSecret),
            None => {
                let _ = [0u8; 32].ct_eq(&digest);
                Err(Refusal::UnknownKey)
            }
        }
    }

    /// The key a verified client certificate's common name maps to.
    pub fn by_cert_cn(&self, cn: &str) -> Option<&Arc<Key>> {
        self.by_cn.get(cn).and_then(|id| self.by_id.get(id))
    }
}

/// `pb.<id>.<64 hex>` → (id, secret).
///
/// ```
/// use posebridge::auth::keys::split_token;
/// let secret = "ab".repeat(32);
/// assert_eq!(split_token(&format!("pb.op-1.{secret}")), Some(("op-1", secret.as_str())));
/// assert_eq!(split_token("pb.op-1.short"), None);
/// assert_eq!(split_token(&format!("xx.op-1.{secret}")), None);
/// ```
pub fn split_token(token: &str) -> Option<(&str, &str)> {
    let (id, secret) = token.strip_prefix(TOKEN_PREFIX)?.rsplit_once('.')?;
    (valid_name(id) && secret.len() == 64 && secret.bytes().all(|b| b.is_ascii_hexdigit()))
        .then_some((id, secret))
}

/// A new key: its record (to append to the keys file) and its token (shown once).
pub fn new_key(id: &str, scopes: &[Scope]) -> Result<(KeyRecord, String), KeysError> {
    if !valid_name(id) {
        return Err(KeysError::BadId(id.to_string()));
    }
    let mut secret = [0u8; 32];
    getrandom::fill(&mut secret).map_err(|e| KeysError::Random(e.to_string()))?;
    let secret = hex::encode(secret);
    let record = KeyRecord {
        id: id.to_string(),
        scopes: scopes.iter().map(Scope::to_string).collect(),
        secret_sha256: hex::encode(Sha256::digest(secret.as_bytes())),
        rate_per_s: None,
        burst: None,
        max_concurrent: None,
        max_sessions: None,
        cert_cn: None,
        created: Some(now_rfc3339()),
    };
    Ok((record, format!("{TOKEN_PREFIX}{id}.{secret}")))
}

/// Appends `record` to the keys file at `path` (created with mode 0600), refusing an id
/// that is already there; the file is re-validated with the new key before writing.
pub fn append(path: &Path, record: &KeyRecord) -> Result<(), KeysError> {
    let io = |source| KeysError::Io {
        path: path.to_path_buf(),
        source,
    };
    let existing = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => return Err(io(e)),
    };
    let block = toml::to_string(&KeysFile {
        key: vec![record.clone()],
    })
    .map_err(|e| KeysError::Parse {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let separator = if existing.is_empty() || existing.ends_with("\n\n") {
        ""
    } else if existing.ends_with('\n') {
        "\n"
    } else {
        "\n\n"
    };
    KeyStore::parse(path, &format!("{existing}{separator}{block}"))?;
    let mut options = std::fs::OpenOptions::new();
    options.create(true).append(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
    let mut file = options.open(path).map_err(io)?;
    file.write_all(format!("{separator}{block}").as_bytes())
        .map_err(io)
}

/// The current UTC time as RFC 3339 (seconds), without a date crate.
fn now_rfc3339() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Howard Hinnant's days-to-civil algorithm.
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn created_keys_verify_and_others_do_not() {
        let dir = std::env::temp_dir().join(format!("pb-keys-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("keys.toml");
        let _ = std::fs::remove_file(&path);
        let (a, token_a) = new_key("op-a", &[Scope::Infer]).unwrap();
        let (b, token_b) = new_key("robot-7", &[Scope::Teleop(Some("so101".into()))]).unwrap();
        append(&path, &a).unwrap();
        append(&path, &b).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            !text.contains(token_a.rsplit('.').next().unwrap()),
            "no secret stored"
        );
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(&path).unwrap().permissions().mode();
            assert_eq!(mode & 0o777, 0o600);
        }
        let store = KeyStore::load(&path).unwrap();
        assert_eq!(store.len(), 2);
        assert_eq!(store.verify(&token_a).unwrap().id, "op-a");
        assert_eq!(store.verify(&token_b).unwrap().scopes, b_scopes());
        // Same id, other secret; unknown id; not a token.
        let forged = format!("pb.op-a.{}", "0".repeat(64));
        assert_eq!(store.verify(&forged).unwrap_err(), Refusal::BadSecret);
        let unknown = token_a.replace("op-a", "op-z");
        assert_eq!(store.verify(&unknown).unwrap_err(), Refusal::UnknownKey);
        assert_eq!(store.verify("hunter2").unwrap_err(), Refusal::Malformed);
        // A second key with the same id is refused and the file is unchanged.
        assert!(matches!(
            append(&path, &a),
            Err(KeysError::Duplicate { .. })
        ));
        assert_eq!(std::fs::read_to_string(&path).unwrap(), text);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn b_scopes() -> Vec<Scope> {
        vec![Scope::Teleop(Some("so101".into()))]
    }

    #[test]
    fn bad_records_are_refused_with_the_key_named() {
        let p = Path::new("keys.toml");
        let hash = "a".repeat(64);
        let cases = [
            (
                format!("[[key]]\nid='x'\nscopes=['root']\nsecret_sha256='{hash}'"),
                "unknown scope",
            ),
            (
                "[[key]]\nid='x'\nscopes=[]\nsecret_sha256='abc'".to_string(),
                "64 hex",
            ),
            (
                format!("[[key]]\nid='a b'\nscopes=[]\nsecret_sha256='{hash}'"),
                "id",
            ),
            (
                format!("[[key]]\nid='x'\nscopes=[]\nsecret_sha256='{hash}'\nrate_per_s=0"),
                "rate_per_s",
            ),
            (
                format!("[[key]]\nid='x'\nscopes=[]\nsecret_sha256='{hash}'\nsecret='s'"),
                "unknown field",
            ),
        ];
        for (text, needle) in cases {
            let e = KeyStore::parse(p, &text).unwrap_err().to_string();
            assert!(e.contains(needle), "{text}: {e}");
        }
    }

    #[test]
    fn rfc3339_has_the_right_shape() {
        let t = now_rfc3339();
        assert_eq!(t.len(), 20, "{t}");
        assert!(t.starts_with("20") && t.ends_with('Z'));
    }
}
