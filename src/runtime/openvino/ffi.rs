//! The slice of OpenVINO's C API (`openvino/c/*.h`) posebridge calls, resolved from
//! `libopenvino_c.so` at run time. Types mirror the headers; every handle is opaque.

use std::ffi::{c_char, c_int, c_void};
use std::path::Path;

/// `ov_status_e`; 0 is `OK`.
pub type Status = c_int;
/// `ov_element_type_e::F32` in the pinned release (2026.5 dropped `UNDEFINED`, so the
/// values moved down by one from 2024's: f32 is 4, not 5). Input tensors are checked
/// against it by OpenVINO itself and outputs by `Model::run`, so a drift is an error.
pub const ELEMENT_F32: u32 = 4;

/// `ov_shape_t`.
#[repr(C)]
pub struct Shape {
    pub rank: i64,
    pub dims: *mut i64,
}

/// `ov_dimension_t` (also `ov_rank_t`).
#[repr(C)]
pub struct Dimension {
    pub min: i64,
    pub max: i64,
}

/// `ov_partial_shape_t`.
#[repr(C)]
pub struct PartialShape {
    pub rank: Dimension,
    pub dims: *mut Dimension,
}

/// Opaque `ov_core_t`, `ov_model_t`, `ov_compiled_model_t`, `ov_infer_request_t`,
/// `ov_tensor_t`.
pub type Handle = *mut c_void;

/// The resolved entry points; `_lib` keeps them valid.
pub struct Api {
    _lib: libloading::Library,
    pub core_create: unsafe extern "C" fn(*mut Handle) -> Status,
    pub read_model_from_memory_buffer:
        unsafe extern "C" fn(Handle, *const c_char, usize, Handle, *mut Handle) -> Status,
    /// Variadic: `property_args_size` key/value C strings follow the out-pointer.
    pub compile_model:
        unsafe extern "C" fn(Handle, Handle, *const c_char, usize, *mut Handle, ...) -> Status,
    pub model_reshape_single_input: unsafe extern "C" fn(Handle, PartialShape) -> Status,
    pub model_free: unsafe extern "C" fn(Handle),
    pub partial_shape_create_static:
        unsafe extern "C" fn(i64, *const i64, *mut PartialShape) -> Status,
    pub partial_shape_free: unsafe extern "C" fn(*mut PartialShape),
    pub compiled_model_free: unsafe extern "C" fn(Handle),
    pub create_infer_request: unsafe extern "C" fn(Handle, *mut Handle) -> Status,
    pub infer_request_free: unsafe extern "C" fn(Handle),
    pub set_input_tensor_by_index: unsafe extern "C" fn(Handle, usize, Handle) -> Status,
    pub infer: unsafe extern "C" fn(Handle) -> Status,
    pub get_tensor: unsafe extern "C" fn(Handle, *const c_char, *mut Handle) -> Status,
    pub tensor_create_from_host_ptr:
        unsafe extern "C" fn(u32, Shape, *mut c_void, *mut Handle) -> Status,
    pub tensor_get_shape: unsafe extern "C" fn(Handle, *mut Shape) -> Status,
    pub tensor_data: unsafe extern "C" fn(Handle, *mut *mut c_void) -> Status,
    pub tensor_get_size: unsafe extern "C" fn(Handle, *mut usize) -> Status,
    pub tensor_free: unsafe extern "C" fn(Handle),
    pub tensor_get_element_type: unsafe extern "C" fn(Handle, *mut u32) -> Status,
    pub shape_create: unsafe extern "C" fn(i64, *const i64, *mut Shape) -> Status,
    pub shape_free: unsafe extern "C" fn(*mut Shape) -> Status,
    pub last_error: unsafe extern "C" fn() -> *const c_char,
    pub compiled_model_get_property:
        unsafe extern "C" fn(Handle, *const c_char, *mut *mut c_char) -> Status,
    pub core_get_property:
        unsafe extern "C" fn(Handle, *const c_char, *const c_char, *mut *mut c_char) -> Status,
    /// `ov_free`: releases a string the library allocated (a property value).
    pub free: unsafe extern "C" fn(*const c_char),
}

impl Api {
    /// Opens the library and resolves every symbol; a missing one names itself.
    pub fn open(path: &Path) -> Result<Self, String> {
        // SAFETY: loading runs the library's initialisers; this is OpenVINO's own C
        // library, found by `super::library::find`.
        let lib = unsafe { libloading::Library::new(path) }.map_err(|e| e.to_string())?;
        macro_rules! sym {
            ($name:literal) => {
                // SAFETY: the field's type is the header's signature of this symbol.
                *unsafe { lib.get(concat!($name, "\0").as_bytes()) }
                    .map_err(|e| format!("{}: {e}", $name))?
            };
        }
        Ok(Self {
            core_create: sym!("ov_core_create"),
            read_model_from_memory_buffer: sym!("ov_core_read_model_from_memory_buffer"),
            compile_model: sym!("ov_core_compile_model"),
            model_reshape_single_input: sym!("ov_model_reshape_single_input"),
            model_free: sym!("ov_model_free"),
            partial_shape_create_static: sym!("ov_partial_shape_create_static"),
            partial_shape_free: sym!("ov_partial_shape_free"),
            compiled_model_free: sym!("ov_compiled_model_free"),
            create_infer_request: sym!("ov_compiled_model_create_infer_request"),
            infer_request_free: sym!("ov_infer_request_free"),
            set_input_tensor_by_index: sym!("ov_infer_request_set_input_tensor_by_index"),
            infer: sym!("ov_infer_request_infer"),
            get_tensor: sym!("ov_infer_request_get_tensor"),
            tensor_create_from_host_ptr: sym!("ov_tensor_create_from_host_ptr"),
            tensor_get_shape: sym!("ov_tensor_get_shape"),
            tensor_data: sym!("ov_tensor_data"),
            tensor_get_size: sym!("ov_tensor_get_size"),
            tensor_free: sym!("ov_tensor_free"),
            tensor_get_element_type: sym!("ov_tensor_get_element_type"),
            shape_create: sym!("ov_shape_create"),
            shape_free: sym!("ov_shape_free"),
            last_error: sym!("ov_get_last_err_msg"),
            compiled_model_get_property: sym!("ov_compiled_model_get_property"),
            core_get_property: sym!("ov_core_get_property"),
            free: sym!("ov_free"),
            _lib: lib,
        })
    }

    /// `Ok` for status 0, else the library's last error message with the status.
    pub fn check(&self, status: Status, what: &str) -> Result<(), String> {
        if status == 0 {
            return Ok(());
        }
        // SAFETY: the C API returns a NUL-terminated thread-local string (or null).
        let msg = unsafe {
            let p = (self.last_error)();
            if p.is_null() {
                String::new()
            } else {
                std::ffi::CStr::from_ptr(p).to_string_lossy().into_owned()
            }
        };
        Err(format!("{what} failed (status {status}): {}", msg.trim()))
    }

    /// A string property: `get` fills the out-pointer (an `ov_*_get_property` call);
    /// the value is copied out and the library's allocation freed.
    pub fn string_property(
        &self,
        get: impl FnOnce(*mut *mut c_char) -> Status,
        what: &str,
    ) -> Result<String, String> {
        let mut value: *mut c_char = std::ptr::null_mut();
        self.check(get(&mut value), what)?;
        if value.is_null() {
            return Err(format!("{what}: no value"));
        }
        // SAFETY: on success the C API hands over a NUL-terminated string it allocated,
        // to be released once with `ov_free`, which happens right after the copy.
        let text = unsafe {
            let text = std::ffi::CStr::from_ptr(value)
                .to_string_lossy()
                .into_owned();
            (self.free)(value);
            text
        };
        Ok(text)
    }
}
