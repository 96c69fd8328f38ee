//! The model table: every model the engine serves and the outputs it reads. Loading
//! (one batcher per model, all built from the same runtime and batching options), metric
//! pre-registration and `GET /v1/models` all walk this one table.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use serde::Serialize;

use super::EngineError;
use crate::batch::{Backend, BatchConfig, Batcher};
use crate::config::Config;
use crate::metrics::Metrics;
use crate::runtime::backend::{
    BackendKind, ModelRole, Precision, Runtime, RuntimeOptions, Session,
};
use crate::runtime::manifest::{Manifest, ModelEntry};
use crate::runtime::session::{Output, SessionOptions};
use crate::runtime::{Element, RuntimeError};

/// The detector model's manifest name.
pub const POSE_DETECTOR: &str = "pose_detection";
/// The landmark model's manifest name (`model_complexity=1`).
pub const POSE_LANDMARKS: &str = "pose_landmark_full";
/// MediaPipe Hands' palm detector (`model_complexity=1`).
pub const PALM_DETECTOR: &str = "palm_detection_full";
/// MediaPipe Hands' landmark model (`model_complexity=1`).
pub const HAND_LANDMARKS: &str = "hand_landmark_full";
/// The elbow MLP used for occlusion fill of single frames.
pub const IK_MLP: &str = "ik_mlp_posebridge";
/// The elbow MLP used in streams, with the arm's history.
pub const IK_MLP_SEQUENCE: &str = "ik_mlp_posebridge_seq";

/// One row of the model table.
#[derive(Clone, Copy, Debug)]
pub struct ModelSpec {
    /// The manifest name.
    pub name: &'static str,
    /// The outputs read, in the order the batcher returns them.
    pub outputs: &'static [&'static str],
    /// What it does, which sets its precision in each tier.
    pub role: ModelRole,
}

/// Every model the engine loads, in load order.
pub const MODELS: [ModelSpec; 6] = [
    ModelSpec {
        name: POSE_DETECTOR,
        outputs: crate::pose::pipeline::DETECTOR_OUTPUTS,
        role: ModelRole::Detector,
    },
    ModelSpec {
        name: POSE_LANDMARKS,
        outputs: crate::pose::pipeline::LANDMARK_OUTPUTS,
        role: ModelRole::Landmarks,
    },
    ModelSpec {
        name: PALM_DETECTOR,
        outputs: crate::hands::pipeline::PALM_OUTPUTS,
        role: ModelRole::Detector,
    },
    ModelSpec {
        name: HAND_LANDMARKS,
        outputs: crate::hands::pipeline::HAND_OUTPUTS,
        role: ModelRole::Landmarks,
    },
    ModelSpec {
        name: IK_MLP,
        outputs: &["elbow"],
        role: ModelRole::Ik,
    },
    ModelSpec {
        name: IK_MLP_SEQUENCE,
        outputs: &["elbow"],
        role: ModelRole::Ik,
    },
];

/// The names of [`MODELS`], for pre-registering the per-model metric series.
///
/// ```
/// use posebridge::engine::{MODEL_NAMES, POSE_DETECTOR, IK_MLP_SEQUENCE};
/// assert_eq!(MODEL_NAMES.len(), 6);
/// assert_eq!((MODEL_NAMES[0], MODEL_NAMES[5]), (POSE_DETECTOR, IK_MLP_SEQUENCE));
/// ```
pub const MODEL_NAMES: [&str; MODELS.len()] = {
    let mut names = [""; MODELS.len()];
    let mut i = 0;
    while i < MODELS.len() {
        names[i] = MODELS[i].name;
        i += 1;
    }
    names
};

/// A model as `GET /v1/models` lists it.
#[derive(Clone, Debug, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ModelInfo {
    pub name: String,
    #[cfg_attr(feature = "openapi", schema(value_type = String))]
    pub path: PathBuf,
    pub workers: usize,
    /// The runtime running it.
    pub backend: BackendKind,
    /// The configured precision tier (what was asked, whatever the CPU can do).
    pub precision: Precision,
    /// The element type the tier asks for this model.
    pub requested_element: Element,
    /// The element type it computes at, read back from the compiled model: `f32` where
    /// the tier asks `bf16` on a CPU without bf16 (no AVX512_BF16 or AMX).
    pub element: Element,
    #[serde(flatten)]
    pub entry: ModelEntry,
}

/// The batcher's seam: a worker thread owns one session of either runtime.
impl Backend for Session {
    fn item_len(&self) -> usize {
        Session::item_len(self)
    }
    fn run(&mut self, input: &[f32]) -> Result<Vec<Output>, RuntimeError> {
        Session::run(self, input)
    }
}

/// The runtime layer's view of `config.runtime`.
pub fn runtime_options(config: &Config) -> RuntimeOptions {
    let r = &config.runtime;
    RuntimeOptions {
        backend: r.backend,
        precision: r.precision,
        session: SessionOptions {
            intra_threads: r.intra_threads,
            spinning: r.spinning,
            provider: r.execution_provider,
        },
        ort_library: r.ort_library.clone(),
        openvino_library: r.openvino_library.clone(),
        openvino_cache: r
            .openvino_cache
            .then(|| {
                r.openvino_cache_dir.clone().or_else(|| {
                    crate::runtime::openvino::cache::default_dir(|k| std::env::var_os(k))
                })
            })
            .flatten(),
        global_pool: config.global_pool(),
    }
}

/// One warning at start when models compute at another element type than their tier
/// asks (a bf16 tier on a CPU without bf16): results are then those of fp32, exact but
/// not faster, and an operator who chose the tier for speed must hear it. Not an error:
/// the same configuration can then run a mixed fleet, and nothing served is less
/// accurate; `GET /v1/models` reports both element types per model.
fn warn_on_fallback(runtime: &Runtime, precision: Precision, infos: &[ModelInfo]) {
    let fallen: Vec<&ModelInfo> = infos
        .iter()
        .filter(|m| m.element != m.requested_element)
        .collect();
    let Some(first) = fallen.first() else {
        return;
    };
    let names: Vec<&str> = fallen.iter().map(|m| m.name.as_str()).collect();
    let capabilities = runtime
        .capabilities()
        .map_or_else(|e| format!("unknown ({e})"), |c| c.join(" "));
    let cause = if capabilities.split(' ').any(|c| c == "BF16") {
        "OpenVINO did not honour the bf16 hint"
    } else {
        "CPU has no bf16"
    };
    tracing::warn!(
        "{cause}: runtime.precision = {} runs {} instead of {} on {} (OpenVINO's \
         OPTIMIZATION_CAPABILITIES: {capabilities}): those models compute as in `exact`, \
         no faster, and DCT-scaled JPEG decoding is the tier's only difference; \
         GET /v1/models reports each model's requested_element and element",
        precision.as_str(),
        first.element.as_str(),
        first.requested_element.as_str(),
        names.join(", "),
    );
}

/// The batchers of every model in the table, taken out by name as the pipelines are built.
pub(super) struct Batchers {
    batchers: BTreeMap<&'static str, Batcher>,
}

impl Batchers {
    /// Loads `config.runtime.workers` sessions of every model in [`MODELS`] (checksums
    /// verified) and starts a batcher for each.
    pub(super) fn spawn(
        runtime: &Runtime,
        config: &Config,
        dir: &Path,
        manifest: &Manifest,
        metrics: &Arc<Metrics>,
    ) -> Result<(Self, Vec<ModelInfo>), EngineError> {
        let r = &config.runtime;
        let options = runtime_options(config);
        let b = &config.batching;
        let batch = BatchConfig {
            max_batch: b.max_batch,
            max_queue_delay: Duration::from_millis(b.max_queue_delay_ms),
            queue_capacity: b.queue_capacity,
            worker_nice: r.worker_nice,
        };
        let mut batchers = BTreeMap::new();
        let mut infos = Vec::with_capacity(MODELS.len());
        for spec in MODELS {
            let sessions = (0..r.workers)
                .map(|_| runtime.load(dir, manifest, spec.name, spec.outputs, spec.role, &options))
                .collect::<Result<Vec<_>, _>>()?;
            let entry = manifest.entry(spec.name)?;
            let requested = r.precision.element(spec.role);
            infos.push(ModelInfo {
                name: spec.name.to_string(),
                path: dir.join(&entry.file),
                workers: r.workers,
                backend: r.backend,
                precision: r.precision,
                requested_element: requested,
                // Every worker's session is compiled alike; the first speaks for all.
                element: sessions.first().map_or(requested, Session::element),
                entry: entry.clone(),
            });
            metrics
                .queue_capacity
                .with_label_values(&[spec.name])
                .set(b.queue_capacity as i64);
            let batcher = Batcher::spawn(spec.name, sessions, batch, metrics.batch_series());
            batchers.insert(spec.name, batcher);
        }
        warn_on_fallback(runtime, r.precision, &infos);
        Ok((Self { batchers }, infos))
    }

    /// Takes one model's batcher out.
    pub(super) fn take(&mut self, name: &str) -> Result<Batcher, EngineError> {
        self.batchers
            .remove(name)
            .ok_or_else(|| EngineError::internal(format!("model {name} is not in the table")))
    }
}
