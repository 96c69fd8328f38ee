//! Locating `libonnxruntime.so` (loaded at run time through `ort`'s `load-dynamic`).
//!
//! An explicit path (config or `--ort-lib`, else `POSEBRIDGE_ORT_LIB`, else
//! `ORT_DYLIB_PATH`) is the only candidate when given: a wrong explicit path is an error,
//! not a silent fallback. Otherwise the search is the project-local install made by
//! `make setup` (`.local/onnxruntime/lib` under the working directory or the source
//! tree), then the binary's own directory and `../lib` (the container layout).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::environment::Environment;

use super::RuntimeError;

/// The ONNX Runtime release whose C API the `ort` crate is built against.
pub const ORT_VERSION: &str = "1.31.1";
/// The environment variable naming the library explicitly.
pub const LIB_ENV: &str = "POSEBRIDGE_ORT_LIB";

fn lib_names() -> [String; 2] {
    [
        format!("libonnxruntime.so.{ORT_VERSION}"),
        "libonnxruntime.so".to_string(),
    ]
}

/// Every path tried, in order.
pub fn candidates(explicit: Option<&Path>) -> Vec<PathBuf> {
    search(
        explicit,
        &[LIB_ENV, "ORT_DYLIB_PATH"],
        ".local/onnxruntime/lib",
        &lib_names(),
    )
}

/// Where a runtime's shared library may be, in order: the explicit path alone when given
/// (else the first non-empty of `env_vars`), since a wrong explicit path is an error and
/// not a silent fallback; otherwise each of `names` in the project-local install
/// `local` under the working directory, the binary's `../lib` and own directory (an
/// installed layout, as in the container), then `local` under the source tree.
pub(crate) fn search(
    explicit: Option<&Path>,
    env_vars: &[&str],
    local: &str,
    names: &[String],
) -> Vec<PathBuf> {
    let named = explicit.map(Path::to_path_buf).or_else(|| {
        env_vars.iter().find_map(|var| {
            std::env::var_os(var)
                .filter(|v| !v.is_empty())
                .map(PathBuf::from)
        })
    });
    if let Some(path) = named {
        return vec![path];
    }
    let mut dirs = Vec::new();
    if let Ok(cwd) = std::env::current_dir() {
        dirs.push(cwd.join(local));
    }
    if let Some(exe_dir) = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf))
    {
        dirs.push(exe_dir.join("../lib"));
        dirs.push(exe_dir);
    }
    dirs.push(Path::new(env!("CARGO_MANIFEST_DIR")).join(local));
    dirs.iter()
        .flat_map(|d| names.iter().map(move |n| d.join(n)))
        .collect()
}

/// The first existing candidate.
pub fn find(explicit: Option<&Path>) -> Result<PathBuf, RuntimeError> {
    first_file(candidates(explicit)).map_err(|searched| RuntimeError::LibraryNotFound {
        version: ORT_VERSION,
        env: LIB_ENV,
        searched,
    })
}

/// The first of `tried` that is a file, else every path tried, comma-separated, for the
/// error that names them.
pub(crate) fn first_file(tried: Vec<PathBuf>) -> Result<PathBuf, String> {
    match tried.iter().find(|p| p.is_file()) {
        Some(p) => Ok(p.clone()),
        None => Err(tried
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")),
    }
}

static LOADED: OnceLock<Result<(PathBuf, Environment), String>> = OnceLock::new();

/// A thread pool shared by every session of the process.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GlobalPool {
    pub intra_threads: usize,
    pub spinning: bool,
}

/// Loads ONNX Runtime once per process and returns the path it came from and the
/// process-wide environment sessions are built in; with `pool`, every session shares one
/// intra-op thread pool. Later calls return the first outcome, whatever they ask for.
pub fn init(
    explicit: Option<&Path>,
    pool: Option<GlobalPool>,
) -> Result<(PathBuf, Environment), RuntimeError> {
    let outcome = LOADED.get_or_init(|| {
        let path = find(explicit).map_err(|e| e.to_string())?;
        let builder = ort::init_from(&path)
            .map_err(|e| format!("could not load ONNX Runtime from {}: {e}", path.display()))?;
        let mut builder = builder.with_name("posebridge");
        if let Some(pool) = pool {
            let options = ort::environment::GlobalThreadPoolOptions::default()
                .with_intra_threads(pool.intra_threads)
                .and_then(|o| o.with_spin_control(pool.spinning))
                .map_err(|e| format!("global thread pool options: {e}"))?;
            builder = builder.with_global_thread_pool(options);
        }
        let env = builder.build().map_err(|e| {
            format!(
                "could not create the ONNX Runtime environment from {}: {e}",
                path.display()
            )
        })?;
        Ok((path, env))
    });
    outcome.clone().map_err(|message| match find(explicit) {
        Err(not_found) => not_found,
        Ok(path) => RuntimeError::LibraryLoad { path, message },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_explicit_library_is_an_error_that_names_the_fix() {
        let err = find(Some(Path::new("/nonexistent/libonnxruntime.so"))).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("make setup") && msg.contains(LIB_ENV) && msg.contains("/nonexistent"),
            "{msg}"
        );
        assert_eq!(candidates(Some(Path::new("/x"))), vec![PathBuf::from("/x")]);
    }
}
