//! The inference runtimes (ONNX Runtime, OpenVINO): finding and loading their shared
//! libraries, the model manifest, precision tiers, and sessions ([`backend`] picks one).
//!
//! Nothing here is async: sessions are owned by batcher worker threads (see `crate::batch`).

pub mod backend;
pub mod library;
pub mod manifest;
pub mod openvino;
pub mod session;

use std::path::PathBuf;

pub use backend::Element;

/// Errors of the runtime layer.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error(
        "ONNX Runtime {version} shared library not found (looked in: {searched}); run `make setup`, \
         or set {env}=/path/to/libonnxruntime.so"
    )]
    LibraryNotFound {
        version: &'static str,
        env: &'static str,
        searched: String,
    },
    #[error("could not load ONNX Runtime from {path}: {message}")]
    LibraryLoad { path: PathBuf, message: String },
    #[error(
        "OpenVINO {version} C library not found (looked in: {searched}); run `make setup`, \
         or set {env}=/path/to/libopenvino_c.so, or run ONNX Runtime instead \
         (runtime.backend = \"onnxruntime\", --backend onnxruntime)"
    )]
    OpenVinoNotFound {
        version: &'static str,
        env: &'static str,
        searched: String,
    },
    #[error("could not load OpenVINO from {path}: {message}")]
    OpenVinoLoad { path: PathBuf, message: String },
    #[error("model manifest {path}: {message}")]
    Manifest { path: PathBuf, message: String },
    #[error("model {model} is not in the manifest")]
    UnknownModel { model: String },
    #[error("model {model}: cannot read {path}: {message}")]
    ModelUnreadable {
        model: String,
        path: PathBuf,
        message: String,
    },
    #[error("model {model}: checksum mismatch for {path}: manifest says {expected}, file is {actual}; the file is corrupt or was replaced")]
    Checksum {
        model: String,
        path: PathBuf,
        expected: String,
        actual: String,
    },
    #[error("model {model}: {message}")]
    Session { model: String, message: String },
    #[error("model {model}: input has {got} values, expected a multiple of {per_item}")]
    InputShape {
        model: String,
        got: usize,
        per_item: usize,
    },
}
