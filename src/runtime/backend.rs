//! Which runtime runs the models and at what precision: the one place that knows both
//! runtimes. The engine asks [`Runtime::load`] for a [`Session`] and hands it to a batcher;
//! nothing above this module sees ONNX Runtime or OpenVINO.

use std::path::{Path, PathBuf};

use ort::environment::Environment;
use serde::{Deserialize, Serialize};

use super::library::{self, GlobalPool};
use super::manifest::Manifest;
use super::openvino::{self, OpenVino};
use super::session::{self, ExecutionProvider, Output, SessionOptions};
use super::RuntimeError;

/// The inference runtime (`runtime.backend`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, clap::ValueEnum)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    /// ONNX Runtime (`libonnxruntime.so`), fp32 only; the one with a CUDA provider.
    Onnxruntime,
    /// OpenVINO on the CPU (`libopenvino_c.so`), with bf16 tiers on CPUs that have it.
    /// The default: same keypoints as ONNX Runtime at fp32 (docs/accuracy.md), faster
    /// on the CPU (docs/performance.md).
    #[default]
    Openvino,
}

/// The precision tier (`runtime.precision`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, clap::ValueEnum)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// fp32 everywhere: MediaPipe parity.
    #[default]
    Exact,
    /// bf16 detectors, fp32 landmark models.
    Fast,
    /// bf16 detectors and landmark models.
    Fastest,
}

/// What a model does, which decides its precision within a tier.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelRole {
    /// Finds regions (pose and palm detectors).
    Detector,
    /// Places keypoints in a region (pose and hand landmark models).
    Landmarks,
    /// The elbow MLPs: tiny, and their output moves the robot directly, so always fp32.
    Ik,
}

/// A model's compute precision.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum Element {
    F32,
    Bf16,
    /// Never asked for; listed so that a CPU plugin running a bf16 hint at f16 (as it may
    /// on ARM) is reported as what it is.
    F16,
}

impl BackendKind {
    /// The name `runtime.backend` and `/v1/models` use.
    pub fn as_str(self) -> &'static str {
        match self {
            BackendKind::Onnxruntime => "onnxruntime",
            BackendKind::Openvino => "openvino",
        }
    }
}

impl Element {
    /// OpenVINO's name for it (`INFERENCE_PRECISION_HINT`).
    pub fn as_str(self) -> &'static str {
        match self {
            Element::F32 => "f32",
            Element::Bf16 => "bf16",
            Element::F16 => "f16",
        }
    }

    /// The element for OpenVINO's name of it; `None` for one posebridge does not know.
    ///
    /// ```
    /// use posebridge::runtime::backend::Element;
    /// assert_eq!(Element::from_openvino("bf16"), Some(Element::Bf16));
    /// assert_eq!(Element::from_openvino("f32"), Some(Element::F32));
    /// assert_eq!(Element::from_openvino("i8"), None);
    /// ```
    pub fn from_openvino(name: &str) -> Option<Self> {
        [Element::F32, Element::Bf16, Element::F16]
            .into_iter()
            .find(|e| e.as_str() == name)
    }
}

impl Precision {
    /// The name `runtime.precision` and `/v1/models` use.
    pub fn as_str(self) -> &'static str {
        match self {
            Precision::Exact => "exact",
            Precision::Fast => "fast",
            Precision::Fastest => "fastest",
        }
    }

    /// The element type a model playing `role` runs at in this tier.
    ///
    /// ```
    /// use posebridge::runtime::backend::{Element, ModelRole, Precision};
    /// assert_eq!(Precision::Exact.element(ModelRole::Detector), Element::F32);
    /// assert_eq!(Precision::Fast.element(ModelRole::Detector), Element::Bf16);
    /// assert_eq!(Precision::Fast.element(ModelRole::Landmarks), Element::F32);
    /// assert_eq!(Precision::Fastest.element(ModelRole::Landmarks), Element::Bf16);
    /// assert_eq!(Precision::Fastest.element(ModelRole::Ik), Element::F32);
    /// ```
    pub fn element(self, role: ModelRole) -> Element {
        match (self, role) {
            (_, ModelRole::Ik) | (Precision::Exact, _) => Element::F32,
            (Precision::Fast, ModelRole::Detector) => Element::Bf16,
            (Precision::Fast, ModelRole::Landmarks) => Element::F32,
            (Precision::Fastest, ModelRole::Detector | ModelRole::Landmarks) => Element::Bf16,
        }
    }
}

/// Whether the backend can run the rest of the `[runtime]` settings; on refusal, the
/// offending field, its value and why (the config layer reports it).
///
/// ```
/// use posebridge::runtime::backend::{check_combination, BackendKind::*, Precision::*};
/// use posebridge::runtime::session::ExecutionProvider::*;
/// assert!(check_combination(Onnxruntime, Exact, Cpu, true).is_ok());
/// assert!(check_combination(Openvino, Fastest, Cpu, false).is_ok());
/// assert_eq!(check_combination(Onnxruntime, Fast, Cpu, false).unwrap_err().0, "runtime.precision");
/// assert_eq!(check_combination(Openvino, Exact, Cuda, false).unwrap_err().0, "runtime.execution_provider");
/// assert_eq!(check_combination(Openvino, Exact, Cpu, true).unwrap_err().0, "runtime.thread_pool");
/// ```
pub fn check_combination(
    backend: BackendKind,
    precision: Precision,
    provider: ExecutionProvider,
    global_pool: bool,
) -> Result<(), (&'static str, String, &'static str)> {
    match backend {
        BackendKind::Onnxruntime if precision != Precision::Exact => Err((
            "runtime.precision",
            format!("{precision:?}").to_lowercase(),
            "ONNX Runtime runs fp32 only: the bf16 tiers need runtime.backend = \"openvino\"",
        )),
        BackendKind::Openvino if provider != ExecutionProvider::Cpu => Err((
            "runtime.execution_provider",
            format!("{provider:?}").to_lowercase(),
            "the openvino backend runs on the CPU only",
        )),
        BackendKind::Openvino if global_pool => Err((
            "runtime.thread_pool",
            "global".to_string(),
            "the global pool is ONNX Runtime's; the openvino backend gives each session its own threads",
        )),
        BackendKind::Onnxruntime | BackendKind::Openvino => Ok(()),
    }
}

/// Everything [`Runtime::init`] and [`Runtime::load`] need.
#[derive(Clone, Debug, PartialEq)]
pub struct RuntimeOptions {
    pub backend: BackendKind,
    pub precision: Precision,
    pub session: SessionOptions,
    pub ort_library: Option<PathBuf>,
    pub openvino_library: Option<PathBuf>,
    /// OpenVINO's compiled-model cache directory (`None`: compile at every start).
    pub openvino_cache: Option<PathBuf>,
    pub global_pool: Option<GlobalPool>,
}

/// A loaded runtime, ready to build sessions.
pub enum Runtime {
    Onnxruntime {
        env: Environment,
        path: PathBuf,
    },
    Openvino {
        ov: &'static OpenVino,
        /// The model cache, when its directory is usable.
        cache: Option<PathBuf>,
    },
}

impl Runtime {
    /// Loads the configured runtime's library (once per process per runtime).
    pub fn init(options: &RuntimeOptions) -> Result<Self, RuntimeError> {
        Ok(match options.backend {
            BackendKind::Onnxruntime => {
                let (path, env) =
                    library::init(options.ort_library.as_deref(), options.global_pool)?;
                Runtime::Onnxruntime { env, path }
            }
            BackendKind::Openvino => Runtime::Openvino {
                ov: OpenVino::init(options.openvino_library.as_deref())?,
                cache: options.openvino_cache.as_deref().and_then(|dir| {
                    openvino::cache::prepare(dir)
                        .inspect(|dir| {
                            tracing::info!(dir = %dir.display(), "OpenVINO model cache")
                        })
                        .map_err(|why| {
                            tracing::warn!(%why, "OpenVINO model cache off: every model compiles at start")
                        })
                        .ok()
                }),
            },
        })
    }

    /// What the CPU can compute at as the runtime sees it (OpenVINO's
    /// `OPTIMIZATION_CAPABILITIES`); empty for ONNX Runtime, which runs fp32 only.
    pub fn capabilities(&self) -> Result<Vec<String>, RuntimeError> {
        match self {
            Runtime::Onnxruntime { .. } => Ok(Vec::new()),
            Runtime::Openvino { ov, .. } => ov.capabilities(),
        }
    }

    /// The shared library the runtime came from.
    pub fn library(&self) -> &Path {
        match self {
            Runtime::Onnxruntime { path, .. } => path,
            Runtime::Openvino { ov, .. } => ov.path(),
        }
    }

    /// Loads `name` (checksum verified) keeping the outputs playing `roles`, at the
    /// precision `options.precision` gives a model playing `role`.
    pub fn load(
        &self,
        dir: &Path,
        manifest: &Manifest,
        name: &str,
        roles: &[&str],
        role: ModelRole,
        options: &RuntimeOptions,
    ) -> Result<Session, RuntimeError> {
        let element = options.precision.element(role);
        match self {
            Runtime::Onnxruntime { env, .. } => {
                if element != Element::F32 {
                    return Err(RuntimeError::Session {
                        model: name.to_string(),
                        message: format!(
                            "ONNX Runtime runs fp32 only; precision {:?} needs the openvino backend",
                            options.precision
                        ),
                    });
                }
                session::Model::load(env, dir, manifest, name, roles, &options.session)
                    .map(Session::Onnxruntime)
            }
            Runtime::Openvino { ov, cache } => ov
                .load(
                    dir,
                    manifest,
                    name,
                    roles,
                    element,
                    options.session.intra_threads,
                    cache.as_deref(),
                )
                .map(Session::Openvino),
        }
    }
}

/// One loaded model on either runtime; owned by one batcher worker thread.
pub enum Session {
    Onnxruntime(session::Model),
    Openvino(openvino::Model),
}

impl Session {
    /// Values in one input item.
    pub fn item_len(&self) -> usize {
        match self {
            Session::Onnxruntime(m) => m.item_len(),
            Session::Openvino(m) => m.item_len(),
        }
    }

    /// The element type the model computes at: f32 on ONNX Runtime; on OpenVINO what
    /// the compiled model reports, which a CPU without bf16 turns from bf16 into f32.
    pub fn element(&self) -> Element {
        match self {
            Session::Onnxruntime(_) => Element::F32,
            Session::Openvino(m) => m.element(),
        }
    }

    /// Runs a batch (items back to back); outputs in the order of the roles at load.
    pub fn run(&mut self, input: &[f32]) -> Result<Vec<Output>, RuntimeError> {
        match self {
            Session::Onnxruntime(m) => m.run(input),
            Session::Openvino(m) => m.run(input),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_match_the_configuration_and_rest_spelling() {
        for b in [BackendKind::Onnxruntime, BackendKind::Openvino] {
            assert_eq!(serde_json::to_value(b).unwrap(), b.as_str());
        }
        for p in [Precision::Exact, Precision::Fast, Precision::Fastest] {
            assert_eq!(serde_json::to_value(p).unwrap(), p.as_str());
        }
        for e in [Element::F32, Element::Bf16, Element::F16] {
            assert_eq!(serde_json::to_value(e).unwrap(), e.as_str());
        }
    }
}
