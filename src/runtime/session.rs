//! One ONNX Runtime session for one model, run synchronously on the caller's thread.

use std::path::Path;

use ort::environment::Environment;
use ort::session::{builder::GraphOptimizationLevel, RunOptions, Session};
use ort::value::TensorRef;
use serde::{Deserialize, Serialize};

use super::manifest::{Manifest, ModelEntry};
use super::RuntimeError;

/// Where a session executes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ExecutionProvider {
    /// ONNX Runtime's CPU kernels.
    #[default]
    Cpu,
    /// NVIDIA CUDA; needs the GPU build of the ONNX Runtime library. Session creation
    /// fails if the library cannot provide it, rather than silently falling back.
    Cuda,
}

/// How sessions are built.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SessionOptions {
    pub intra_threads: usize,
    /// Whether idle intra-op threads spin; off by default because several sessions on
    /// few cores steal each other's time while spinning.
    pub spinning: bool,
    pub provider: ExecutionProvider,
}

impl Default for SessionOptions {
    fn default() -> Self {
        Self {
            intra_threads: 1,
            spinning: false,
            provider: ExecutionProvider::Cpu,
        }
    }
}

/// One output of one run, for the whole batch.
#[derive(Clone, Debug, PartialEq)]
pub struct Output {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

impl Output {
    /// The slice belonging to batch item `i`.
    pub fn item(&self, i: usize) -> &[f32] {
        let per = self.data.len() / self.shape.first().copied().unwrap_or(1).max(1);
        &self.data[i * per..(i + 1) * per]
    }
}

/// The input's name, the shape of one input item and the output names playing `roles` (in that order),
/// from the manifest: the model must take one f32 input `[batch, fixed dims...]`.
pub(crate) fn model_io(entry: &ModelEntry, roles: &[&str]) -> Result<ModelIo, String> {
    let mut outputs = Vec::new();
    for role in roles {
        let out = entry
            .output(role)
            .ok_or_else(|| format!("manifest has no output with role {role}"))?;
        outputs.push(out.to_string());
    }
    let input = entry
        .inputs
        .first()
        .ok_or_else(|| "manifest lists no input".to_string())?;
    let dims: Vec<usize> = input
        .shape
        .iter()
        .skip(1)
        .filter_map(|d| d.as_u64().map(|v| v as usize))
        .collect();
    if dims.is_empty() || dims.len() + 1 != input.shape.len() {
        return Err("input must be [batch, fixed dims...]".to_string());
    }
    Ok(ModelIo {
        input: input.name.clone(),
        item_shape: dims,
        outputs,
    })
}

/// What [`model_io`] reads from the manifest.
pub(crate) struct ModelIo {
    pub input: String,
    pub item_shape: Vec<usize>,
    pub outputs: Vec<String>,
}

/// A loaded model: one f32 input `[batch, ...]` (NHWC images, or feature vectors) and the
/// outputs the pipeline reads.
pub struct Model {
    name: String,
    session: Session,
    input_name: String,
    /// The shape of one item (e.g. height, width, channels for an image model).
    item_shape: Vec<usize>,
    outputs: Vec<String>,
    run_options: RunOptions<ort::session::HasSelectedOutputs>,
}

impl Model {
    /// Loads `name` from `dir` after checking its checksum, keeping the outputs playing
    /// `roles` (in that order); other outputs are never computed.
    pub fn load(
        env: &Environment,
        dir: &Path,
        manifest: &Manifest,
        name: &str,
        roles: &[&str],
        options: &SessionOptions,
    ) -> Result<Self, RuntimeError> {
        let session_err = |e: &dyn std::fmt::Display| RuntimeError::Session {
            model: name.to_string(),
            message: e.to_string(),
        };
        let entry = manifest.entry(name)?;
        let (_, bytes) = manifest.read_verified(dir, name)?;
        let ModelIo {
            input,
            item_shape,
            outputs,
        } = model_io(entry, roles).map_err(|m| session_err(&m))?;

        let mut builder = Session::builder(env)
            .map_err(|e| session_err(&e))?
            .with_optimization_level(GraphOptimizationLevel::All)
            .map_err(|e| session_err(&e))?
            .with_intra_threads(options.intra_threads.max(1))
            .map_err(|e| session_err(&e))?
            .with_intra_op_spinning(options.spinning)
            .map_err(|e| session_err(&e))?;
        if options.provider == ExecutionProvider::Cuda {
            builder = builder
                .with_execution_providers([ort::ep::CUDA::default().build().error_on_failure()])
                .map_err(|e| session_err(&e))?;
        }
        let session = builder
            .commit_from_memory(&bytes)
            .map_err(|e| session_err(&e))?;
        let mut selector = ort::session::OutputSelector::no_default();
        for out in &outputs {
            selector = selector.with(out.clone());
        }
        let run_options = RunOptions::new()
            .map_err(|e| session_err(&e))?
            .with_outputs(selector);
        Ok(Self {
            name: name.to_string(),
            session,
            input_name: input,
            item_shape,
            outputs,
            run_options,
        })
    }

    /// The model's name in the manifest.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Values in one input item (h·w·c).
    pub fn item_len(&self) -> usize {
        self.item_shape.iter().product()
    }

    /// Runs a batch: `input` holds `n` items back to back. Returns the selected outputs in
    /// the order of the roles given to [`Model::load`].
    pub fn run(&mut self, input: &[f32]) -> Result<Vec<Output>, RuntimeError> {
        let per_item = self.item_len();
        let n = batch_items(&self.name, input, per_item)?;
        let shape: Vec<usize> = std::iter::once(n)
            .chain(self.item_shape.iter().copied())
            .collect();
        let session_err = |e: ort::Error| RuntimeError::Session {
            model: self.name.clone(),
            message: e.to_string(),
        };
        let tensor = TensorRef::from_array_view((shape, input)).map_err(session_err)?;
        let outputs = self
            .session
            .run_with_options(
                ort::inputs![self.input_name.as_str() => tensor],
                &self.run_options,
            )
            .map_err(|e| RuntimeError::Session {
                model: self.name.clone(),
                message: e.to_string(),
            })?;
        let mut result = Vec::with_capacity(self.outputs.len());
        for name in &self.outputs {
            let value = outputs
                .get(name.as_str())
                .ok_or_else(|| RuntimeError::Session {
                    model: self.name.clone(),
                    message: format!("output {name} missing from the run"),
                })?;
            let (shape, data) =
                value
                    .try_extract_tensor::<f32>()
                    .map_err(|e| RuntimeError::Session {
                        model: self.name.clone(),
                        message: e.to_string(),
                    })?;
            result.push(Output {
                shape: shape.iter().map(|&d| d.max(0) as usize).collect(),
                data: data.to_vec(),
            });
        }
        Ok(result)
    }
}

/// How many items of `per_item` values `input` holds: a whole, non-zero number, else the
/// batch is refused naming `model` (a runtime never sees a ragged tensor).
pub(crate) fn batch_items(
    model: &str,
    input: &[f32],
    per_item: usize,
) -> Result<usize, RuntimeError> {
    if input.is_empty() || per_item == 0 || input.len() % per_item != 0 {
        return Err(RuntimeError::InputShape {
            model: model.to_string(),
            got: input.len(),
            per_item,
        });
    }
    Ok(input.len() / per_item)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_batch_is_a_whole_nonzero_number_of_items() {
        assert_eq!(batch_items("m", &[0.0; 6], 3).ok(), Some(2));
        assert_eq!(batch_items("m", &[0.0; 3], 3).ok(), Some(1));
        for (input, per_item) in [(&[0.0; 5][..], 3), (&[][..], 3), (&[0.0; 3][..], 0)] {
            assert!(matches!(
                batch_items("m", input, per_item),
                Err(RuntimeError::InputShape { .. })
            ));
        }
    }
}
