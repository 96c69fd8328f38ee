//! OpenVINO on the CPU through its C API (`libopenvino_c.so`, loaded at run time from the
//! PyPI `openvino` wheel that `make setup` unpacks into `.local/openvino/lib`).
//!
//! A small FFI of our own (`ffi`) rather than the `openvino` crate: the dozen calls used
//! here resolve through `libloading` (already built for `ort`), so the backend adds no
//! crate, no build script and no pinning of the crate's API level to the wheel's.
//!
//! Every model is compiled with its precision hint and CPU pinning set explicitly
//! (OpenVINO defaults to bf16 on AMX CPUs and pins threads, which halves throughput with
//! two compiled models), one stream, `intra_threads` threads, and its input reshaped to a
//! static batch of 1; a batch of `n` items runs as `n` inferences. With a cache directory
//! (`cache`), a compiled model is imported from it instead of compiled again.

pub mod cache;
mod ffi;

use std::ffi::{c_void, CString};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use super::manifest::Manifest;
use super::session::Output;
use super::{Element, RuntimeError};

/// The wheel `tools/setup_openvino.sh` installs.
pub const OPENVINO_VERSION: &str = "2026.5.0";
/// The environment variable naming `libopenvino_c.so` explicitly.
pub const LIB_ENV: &str = "POSEBRIDGE_OPENVINO_LIB";
/// The C library's file name in the wheel (its SONAME carries the release, 2026.5 → 2650).
const LIB_NAME: &str = "libopenvino_c.so.2650";

/// Every path tried, in order: the explicit one alone when given (config or
/// `POSEBRIDGE_OPENVINO_LIB`), else the project-local install under the working directory,
/// the binary's `../lib` and own directory (container layout), then the source tree.
pub fn candidates(explicit: Option<&Path>) -> Vec<PathBuf> {
    super::library::search(
        explicit,
        &[LIB_ENV],
        ".local/openvino/lib",
        &[LIB_NAME.to_string(), "libopenvino_c.so".to_string()],
    )
}

/// The first existing candidate.
pub fn find(explicit: Option<&Path>) -> Result<PathBuf, RuntimeError> {
    super::library::first_file(candidates(explicit)).map_err(|searched| {
        RuntimeError::OpenVinoNotFound {
            version: OPENVINO_VERSION,
            env: LIB_ENV,
            searched,
        }
    })
}

/// The loaded library and one `ov_core_t` for the process (never freed: compiled models
/// keep plugins it owns alive, and it lives as long as they may).
pub struct OpenVino {
    api: ffi::Api,
    core: ffi::Handle,
    path: PathBuf,
}

// SAFETY: `ov_core_t` is thread-safe (OpenVINO documents Core as usable from any thread);
// the API table is plain function pointers.
unsafe impl Send for OpenVino {}
// SAFETY: as above; `compile_model` and `read_model` may be called concurrently.
unsafe impl Sync for OpenVino {}

static LOADED: OnceLock<Result<OpenVino, String>> = OnceLock::new();

impl OpenVino {
    /// Loads OpenVINO once per process; later calls return the first outcome.
    pub fn init(explicit: Option<&Path>) -> Result<&'static OpenVino, RuntimeError> {
        let outcome = LOADED.get_or_init(|| {
            let path = find(explicit).map_err(|e| e.to_string())?;
            let api = ffi::Api::open(&path)?;
            let mut core: ffi::Handle = std::ptr::null_mut();
            // SAFETY: out-pointer to a local.
            api.check(unsafe { (api.core_create)(&mut core) }, "ov_core_create")?;
            Ok(OpenVino { api, core, path })
        });
        outcome.as_ref().map_err(|message| match find(explicit) {
            Err(not_found) => not_found,
            Ok(path) => RuntimeError::OpenVinoLoad {
                path,
                message: message.clone(),
            },
        })
    }

    /// Where the C library was loaded from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The CPU plugin's `OPTIMIZATION_CAPABILITIES` (`FP32`, `INT8`, `BF16`, ...): what
    /// this machine can compute at, as OpenVINO sees it.
    pub fn capabilities(&self) -> Result<Vec<String>, RuntimeError> {
        let not_read = |message: String| RuntimeError::OpenVinoLoad {
            path: self.path.clone(),
            message,
        };
        let (device, key) = (c"CPU", c"OPTIMIZATION_CAPABILITIES");
        let api = &self.api;
        let value = api
            .string_property(
                // SAFETY: the core is valid and both strings are static.
                |out| unsafe {
                    (api.core_get_property)(self.core, device.as_ptr(), key.as_ptr(), out)
                },
                "get OPTIMIZATION_CAPABILITIES",
            )
            .map_err(not_read)?;
        Ok(value
            .split(|ch: char| ch.is_whitespace() || ch == ',')
            .filter(|s| !s.is_empty())
            .map(str::to_string)
            .collect())
    }

    /// Reads `name` from `dir` (checksum verified), fixes its input to batch 1 and
    /// compiles it for the CPU at `element` precision with `threads` inference threads,
    /// or imports it from `cache` (a directory [`cache::prepare`] accepted) when an
    /// earlier start compiled it with the same settings.
    #[allow(clippy::too_many_arguments)]
    pub fn load(
        &'static self,
        dir: &Path,
        manifest: &Manifest,
        name: &str,
        roles: &[&str],
        element: Element,
        threads: usize,
        cache: Option<&Path>,
    ) -> Result<Model, RuntimeError> {
        let err = |message: String| RuntimeError::Session {
            model: name.to_string(),
            message,
        };
        let entry = manifest.entry(name)?;
        let (_, bytes) = manifest.read_verified(dir, name)?;
        let io = super::session::model_io(entry, roles).map_err(err)?;
        let item_shape = io.item_shape;
        let outputs = io
            .outputs
            .into_iter()
            .map(|o| CString::new(o).map_err(|e| err(e.to_string())))
            .collect::<Result<Vec<_>, _>>()?;
        let api = &self.api;
        let mut model = Owned::new(api.model_free);
        api.check(
            // SAFETY: the buffer outlives the call (OpenVINO copies what it keeps); weights
            // are inside the ONNX file, so the weights tensor is null.
            unsafe {
                (api.read_model_from_memory_buffer)(
                    self.core,
                    bytes.as_ptr().cast(),
                    bytes.len(),
                    std::ptr::null_mut(),
                    &mut model.0,
                )
            },
            "read_model",
        )
        .map_err(err)?;
        let dims: Vec<i64> = std::iter::once(1)
            .chain(item_shape.iter().map(|&d| d as i64))
            .collect();
        let mut shape = ffi::PartialShape {
            rank: ffi::Dimension { min: 0, max: 0 },
            dims: std::ptr::null_mut(),
        };
        // SAFETY: `dims` is valid for its length; the shape is freed right after use.
        unsafe {
            api.check(
                (api.partial_shape_create_static)(dims.len() as i64, dims.as_ptr(), &mut shape),
                "partial_shape_create_static",
            )
            .map_err(err)?;
            let copy = ffi::PartialShape {
                rank: ffi::Dimension {
                    min: shape.rank.min,
                    max: shape.rank.max,
                },
                dims: shape.dims,
            };
            let status = (api.model_reshape_single_input)(model.0, copy);
            (api.partial_shape_free)(&mut shape);
            api.check(status, "reshape to batch 1").map_err(err)?;
        }
        let keys = [
            ("INFERENCE_PRECISION_HINT", element.as_str().to_string()),
            ("ENABLE_CPU_PINNING", "NO".to_string()),
            ("INFERENCE_NUM_THREADS", threads.max(1).to_string()),
            ("NUM_STREAMS", "1".to_string()),
            // OpenVINO keys a blob by the model (after the reshape) and these properties,
            // so a changed model or setting compiles afresh. Empty: no cache.
            (
                "CACHE_DIR",
                cache.map_or_else(String::new, |d| d.display().to_string()),
            ),
        ];
        let c = |s: &str| CString::new(s).map_err(|e| err(e.to_string()));
        let props = keys
            .iter()
            .map(|(k, v)| Ok((c(k)?, c(v)?)))
            .collect::<Result<Vec<_>, RuntimeError>>()?;
        let device = c("CPU")?;
        let mut compiled = Owned::new(api.compiled_model_free);
        api.check(
            // SAFETY: 10 variadic C-string arguments, as `property_args_size` says; every
            // string outlives the call.
            unsafe {
                (api.compile_model)(
                    self.core,
                    model.0,
                    device.as_ptr(),
                    2 * props.len(),
                    &mut compiled.0,
                    props[0].0.as_ptr(),
                    props[0].1.as_ptr(),
                    props[1].0.as_ptr(),
                    props[1].1.as_ptr(),
                    props[2].0.as_ptr(),
                    props[2].1.as_ptr(),
                    props[3].0.as_ptr(),
                    props[3].1.as_ptr(),
                    props[4].0.as_ptr(),
                    props[4].1.as_ptr(),
                )
            },
            "compile_model",
        )
        .map_err(err)?;
        let key = c("INFERENCE_PRECISION_HINT")?;
        // What the plugin will compute at, which is not always what was asked: a CPU
        // without bf16 (no AVX512_BF16 or AMX) compiles a bf16 hint as f32.
        let effective = api
            .string_property(
                // SAFETY: the compiled model is valid and `key` outlives the call.
                |out| unsafe { (api.compiled_model_get_property)(compiled.0, key.as_ptr(), out) },
                "get INFERENCE_PRECISION_HINT",
            )
            .map_err(err)?;
        let effective = Element::from_openvino(effective.trim()).ok_or_else(|| {
            err(format!(
                "the compiled model reports INFERENCE_PRECISION_HINT {effective:?}, \
                 not an element type posebridge knows (f32, bf16, f16)"
            ))
        })?;
        let mut request = Owned::new(api.infer_request_free);
        api.check(
            // SAFETY: out-pointer to a local; the compiled model is valid.
            unsafe { (api.create_infer_request)(compiled.0, &mut request.0) },
            "create_infer_request",
        )
        .map_err(err)?;
        Ok(Model {
            ov: self,
            name: name.to_string(),
            item_shape,
            outputs,
            element: effective,
            request,
            _compiled: compiled,
        })
    }
}

/// A handle freed by its C destructor when dropped.
struct Owned(ffi::Handle, unsafe extern "C" fn(ffi::Handle));

impl Owned {
    fn new(free: unsafe extern "C" fn(ffi::Handle)) -> Self {
        Self(std::ptr::null_mut(), free)
    }
}

impl Drop for Owned {
    fn drop(&mut self) {
        if !self.0.is_null() {
            // SAFETY: created by the matching `*_create`/`read`/`compile` call, freed once.
            unsafe { (self.1)(self.0) }
        }
    }
}

/// One compiled model with its infer request; owned by one batcher worker thread.
pub struct Model {
    ov: &'static OpenVino,
    name: String,
    item_shape: Vec<usize>,
    outputs: Vec<CString>,
    element: Element,
    // Declared before `_compiled` so the request is freed first.
    request: Owned,
    _compiled: Owned,
}

// SAFETY: an infer request may move between threads; it is used by one at a time
// (`run` takes `&mut self`).
unsafe impl Send for Model {}

impl Model {
    /// The model's name in the manifest.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Values in one input item.
    pub fn item_len(&self) -> usize {
        self.item_shape.iter().product()
    }

    /// The element type the compiled model computes at, read back from OpenVINO (not
    /// the hint it was compiled with).
    pub fn element(&self) -> Element {
        self.element
    }

    /// Runs `input` (items back to back, one inference each) and returns the selected
    /// outputs for the whole batch, in the order of the roles given at load.
    pub fn run(&mut self, input: &[f32]) -> Result<Vec<Output>, RuntimeError> {
        let per_item = self.item_len();
        let n = super::session::batch_items(&self.name, input, per_item)?;
        let mut result: Vec<Output> = Vec::with_capacity(self.outputs.len());
        for item in input.chunks_exact(per_item) {
            let outs = self.run_one(item)?;
            if result.is_empty() {
                result = outs
                    .into_iter()
                    .map(|o| {
                        let mut shape = o.shape;
                        if let Some(b) = shape.first_mut() {
                            *b = n;
                        }
                        let mut data = Vec::with_capacity(o.data.len() * n);
                        data.extend_from_slice(&o.data);
                        Output { shape, data }
                    })
                    .collect();
            } else {
                for (acc, o) in result.iter_mut().zip(outs) {
                    acc.data.extend_from_slice(&o.data);
                }
            }
        }
        Ok(result)
    }

    fn run_one(&mut self, item: &[f32]) -> Result<Vec<Output>, RuntimeError> {
        let api = &self.ov.api;
        let err = |message: String| RuntimeError::Session {
            model: self.name.clone(),
            message,
        };
        let dims: Vec<i64> = std::iter::once(1)
            .chain(self.item_shape.iter().map(|&d| d as i64))
            .collect();
        let mut shape = ffi::Shape {
            rank: 0,
            dims: std::ptr::null_mut(),
        };
        let mut input = Owned::new(api.tensor_free);
        // SAFETY: the tensor wraps `item` without copying and is released (end of this
        // function) before `item`'s borrow ends; OpenVINO only reads an input tensor.
        unsafe {
            api.check(
                (api.shape_create)(dims.len() as i64, dims.as_ptr(), &mut shape),
                "shape_create",
            )
            .map_err(err)?;
            let status = (api.tensor_create_from_host_ptr)(
                ffi::ELEMENT_F32,
                ffi::Shape {
                    rank: shape.rank,
                    dims: shape.dims,
                },
                item.as_ptr() as *mut c_void,
                &mut input.0,
            );
            (api.shape_free)(&mut shape);
            api.check(status, "tensor_create_from_host_ptr")
                .map_err(err)?;
            api.check(
                (api.set_input_tensor_by_index)(self.request.0, 0, input.0),
                "set_input_tensor",
            )
            .map_err(err)?;
            api.check((api.infer)(self.request.0), "infer")
                .map_err(err)?;
        }
        let mut result = Vec::with_capacity(self.outputs.len());
        for name in &self.outputs {
            let mut tensor = Owned::new(api.tensor_free);
            // SAFETY: the output tensor is valid until freed at the end of this iteration;
            // its element type is checked to be f32 and it
            // holds `size` values, copied out before the free.
            let out = unsafe {
                api.check(
                    (api.get_tensor)(self.request.0, name.as_ptr(), &mut tensor.0),
                    "get_tensor",
                )
                .map_err(err)?;
                let mut element = 0u32;
                api.check(
                    (api.tensor_get_element_type)(tensor.0, &mut element),
                    "tensor_get_element_type",
                )
                .map_err(err)?;
                if element != ffi::ELEMENT_F32 {
                    return Err(err(format!(
                        "output {name:?} has element type {element}, expected f32"
                    )));
                }
                let mut size = 0usize;
                api.check(
                    (api.tensor_get_size)(tensor.0, &mut size),
                    "tensor_get_size",
                )
                .map_err(err)?;
                let mut data: *mut c_void = std::ptr::null_mut();
                api.check((api.tensor_data)(tensor.0, &mut data), "tensor_data")
                    .map_err(err)?;
                let mut s = ffi::Shape {
                    rank: 0,
                    dims: std::ptr::null_mut(),
                };
                api.check((api.tensor_get_shape)(tensor.0, &mut s), "tensor_get_shape")
                    .map_err(err)?;
                let shape = if s.dims.is_null() {
                    Vec::new()
                } else {
                    std::slice::from_raw_parts(s.dims, s.rank.max(0) as usize)
                        .iter()
                        .map(|&d| d.max(0) as usize)
                        .collect()
                };
                (api.shape_free)(&mut s);
                if data.is_null() && size > 0 {
                    return Err(err(format!("output {name:?} has no data")));
                }
                let values = if size == 0 {
                    Vec::new()
                } else {
                    std::slice::from_raw_parts(data as *const f32, size).to_vec()
                };
                Output {
                    shape,
                    data: values,
                }
            };
            result.push(out);
        }
        Ok(result)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_explicit_library_is_an_error_that_names_the_fix() {
        let err = find(Some(Path::new("/nonexistent/libopenvino_c.so"))).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("make setup") && msg.contains(LIB_ENV) && msg.contains("/nonexistent"),
            "{msg}"
        );
        assert_eq!(candidates(Some(Path::new("/x"))), vec![PathBuf::from("/x")]);
    }
}
