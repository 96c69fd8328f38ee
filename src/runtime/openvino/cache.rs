//! OpenVINO's model cache (`CACHE_DIR`): a compiled model is written there once and
//! imported on later starts instead of compiled again, which is most of OpenVINO's
//! start-up time. The directory holds code OpenVINO will load, so it is used only when it
//! is ours alone: created 0700, owned by this user, not writable by group or others.
//! Anything else (unwritable, foreign, a file in the way) turns the cache off with a
//! warning; a start never fails for want of a cache.

use std::fs::DirBuilder;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// Where the cache lives when `runtime.openvino_cache_dir` is unset: systemd's
/// `CacheDirectory=` (`$CACHE_DIRECTORY`), else `$XDG_CACHE_HOME/posebridge`, else
/// `$HOME/.cache/posebridge`; within it, one directory per OpenVINO release (a blob is
/// only valid for the release that wrote it). `None` when none of the variables is set.
///
/// ```
/// use std::path::Path;
/// use posebridge::runtime::openvino::cache::default_dir;
/// let env = |k: &str| (k == "XDG_CACHE_HOME").then(|| "/c".into());
/// assert_eq!(default_dir(env).unwrap(), Path::new("/c/posebridge/openvino-2026.5.0"));
/// let env = |k: &str| (k == "CACHE_DIRECTORY").then(|| "/var/cache/pb".into());
/// assert_eq!(default_dir(env).unwrap(), Path::new("/var/cache/pb/openvino-2026.5.0"));
/// assert!(default_dir(|_| None).is_none());
/// ```
pub fn default_dir(env: impl Fn(&str) -> Option<std::ffi::OsString>) -> Option<PathBuf> {
    let set = |k: &str| env(k).filter(|v| !v.is_empty()).map(PathBuf::from);
    let base = set("CACHE_DIRECTORY")
        .or_else(|| set("XDG_CACHE_HOME").map(|d| d.join("posebridge")))
        .or_else(|| set("HOME").map(|d| d.join(".cache").join("posebridge")))?;
    Some(base.join(format!("openvino-{}", super::OPENVINO_VERSION)))
}

/// The cache directory to pass as `CACHE_DIR`, created 0700 if missing; `Err` says why
/// it cannot be used (the caller logs it and compiles without a cache).
pub fn prepare(dir: &Path) -> Result<PathBuf, String> {
    // Every component created here is 0700 too: nothing of ours is left world-readable.
    DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(dir)
        .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let meta = std::fs::metadata(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    if !meta.is_dir() {
        return Err(format!("{} is not a directory", dir.display()));
    }
    // SAFETY: geteuid has no preconditions and cannot fail.
    let uid = unsafe { libc::geteuid() };
    if meta.uid() != uid {
        return Err(format!(
            "{} belongs to uid {}, not to this process's {uid}",
            dir.display(),
            meta.uid()
        ));
    }
    if meta.permissions().mode() & 0o022 != 0 {
        return Err(format!(
            "{} is writable by group or others (mode {:o}); make it 0700",
            dir.display(),
            meta.permissions().mode() & 0o777
        ));
    }
    // Owned but read-only (a read-only mount, mode 0500): a write would fail mid-start.
    let probe = dir.join(format!(".probe-{}", std::process::id()));
    std::fs::write(&probe, b"")
        .and_then(|()| std::fs::remove_file(&probe))
        .map_err(|e| format!("{} is not writable: {e}", dir.display()))?;
    Ok(dir.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("pb-ovcache-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_missing_directory_is_created_0700_with_its_parents() {
        let root = scratch("new");
        let dir = root.join("a/b");
        assert_eq!(prepare(&dir).unwrap(), dir);
        for d in [&root, &root.join("a"), &dir] {
            let mode = std::fs::metadata(d).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode, 0o700, "{}", d.display());
        }
        assert!(prepare(&dir).is_ok(), "an existing one is fine");
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn shared_unwritable_or_non_directories_are_refused() {
        let root = scratch("bad");
        prepare(&root).unwrap();
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o777)).unwrap();
        let err = prepare(&root).unwrap_err();
        assert!(err.contains("writable by group or others"), "{err}");
        let file = root.join("file");
        std::fs::write(&file, b"x").unwrap();
        assert!(prepare(&file).is_err());
        assert!(prepare(&file.join("sub")).is_err());
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o700)).unwrap();
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn a_read_only_directory_is_refused_unless_root() {
        let root = scratch("ro");
        prepare(&root).unwrap();
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o500)).unwrap();
        // SAFETY: no preconditions.
        let is_root = unsafe { libc::geteuid() } == 0;
        // Root writes through mode bits; the probe then passes, which is right for root.
        assert_eq!(prepare(&root).is_err(), !is_root);
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o700)).unwrap();
        std::fs::remove_dir_all(&root).unwrap();
    }
}
