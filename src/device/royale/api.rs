//! `libroyale.so` loaded at run time: every symbol the backend calls, resolved once when
//! the library opens (so a missing one is named before any camera is touched), and
//! Royale's status codes as errors with Royale's own text.

use super::abi::{self, symbols, ExtendedDataCallback, Status};
use std::ffi::{c_char, CStr, CString};
use std::path::{Path, PathBuf};

/// Why the Royale backend could not do what it was asked.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RoyaleError {
    #[error("cannot load the Royale library {path}: {detail} (install pmd's Royale SDK, or name its libroyale.so: [royale] library, or pptof board --library)")]
    Library { path: PathBuf, detail: String },
    #[error(
        "{path} has no symbol `{name}`: not a Royale library of CAPI version 31000 (Royale 3.x)"
    )]
    Symbol { path: PathBuf, name: &'static str },
    #[error("Royale could not create its camera manager")]
    Manager,
    #[error("no camera is connected (Royale lists none): is the board plugged in, and may this user open it (udev rules)?")]
    NoCamera,
    #[error("no connected camera has the id `{wanted}`; connected: {connected}")]
    CameraNotFound { wanted: String, connected: String },
    #[error("Royale could not open camera `{0}`")]
    Open(String),
    #[error("{call}: Royale status {status}: {text}")]
    Status {
        call: &'static str,
        status: Status,
        text: String,
    },
    #[error("raw data needs Royale access level 2; this camera is at level {0}: give an activation code ([royale] activation_code or activation_code_file)")]
    AccessLevel(u32),
    #[error("use case `{wanted}` is not one of this camera's: {available}")]
    UseCase { wanted: String, available: String },
    #[error("exposure {value} us is outside this camera's limits, {lo}..={hi} us")]
    Exposure { value: u32, lo: u32, hi: u32 },
    #[error("{0}")]
    Invalid(String),
}

type CreateWithCode = unsafe extern "C" fn(*const c_char) -> u64;
type GetConnected = unsafe extern "C" fn(u64, *mut u32) -> *mut *mut c_char;
type CreateCamera = unsafe extern "C" fn(u64, *const c_char) -> u64;
type Destroy = unsafe extern "C" fn(u64);
type FreeStrings = unsafe extern "C" fn(*mut *mut c_char, u32);
type StatusString = unsafe extern "C" fn(Status) -> *mut c_char;
type Call = unsafe extern "C" fn(u64) -> Status;
type GetStrings = unsafe extern "C" fn(u64, *mut *mut *mut c_char, *mut u32) -> Status;
type SetString = unsafe extern "C" fn(u64, *const c_char) -> Status;
type SetExposure = unsafe extern "C" fn(u64, u16, u32) -> Status;
type GetLimits = unsafe extern "C" fn(u64, u16, *mut u32, *mut u32) -> Status;
type SetU16 = unsafe extern "C" fn(u64, u16) -> Status;
type GetU16 = unsafe extern "C" fn(u64, *mut u16) -> Status;
type GetU32 = unsafe extern "C" fn(u64, *mut u32) -> Status;
type GetBool = unsafe extern "C" fn(u64, *mut bool) -> Status;
type GetLens = unsafe extern "C" fn(u64, *mut abi::LensParameters) -> Status;
type FreeLens = unsafe extern "C" fn(*mut abi::LensParameters);
type SetListener = unsafe extern "C" fn(u64, Option<ExtendedDataCallback>) -> Status;
type SetEvents = unsafe extern "C" fn(u64, Option<abi::EventCallback>) -> Status;
type WriteRegisters = unsafe extern "C" fn(u64, *mut *mut abi::PairStringU64, u32) -> Status;

/// The loaded library and its functions.
pub struct Api {
    pub path: PathBuf,
    pub create_with_code: CreateWithCode,
    pub get_connected: GetConnected,
    pub create_camera: CreateCamera,
    pub destroy_manager: Destroy,
    pub free_strings: FreeStrings,
    status_string: StatusString,
    pub initialize: Call,
    pub get_use_cases: GetStrings,
    pub set_use_case: SetString,
    pub set_exposure: SetExposure,
    pub get_exposure_limits: GetLimits,
    pub set_frame_rate: SetU16,
    pub get_width: GetU16,
    pub get_height: GetU16,
    pub get_lens: GetLens,
    pub free_lens: FreeLens,
    pub is_connected: GetBool,
    pub get_access_level: GetU32,
    pub set_callback_data: SetU16,
    pub register_data_listener: SetListener,
    pub register_event_listener: SetEvents,
    pub write_registers: WriteRegisters,
    pub start_capture: Call,
    pub stop_capture: Call,
    pub destroy_camera: Destroy,
    /// Kept open for as long as the functions above may be called.
    pub library: libloading::Library,
}

impl Api {
    /// Load `path` and resolve every symbol.
    pub fn load(path: &Path) -> Result<Api, RoyaleError> {
        // SAFETY: loading a shared library runs its initialisers; Royale's (and ours) have
        // no requirements on the caller.
        let library =
            unsafe { libloading::Library::new(path) }.map_err(|e| RoyaleError::Library {
                path: path.to_owned(),
                detail: e.to_string(),
            })?;
        macro_rules! sym {
            ($name:expr) => {{
                // SAFETY: each symbol is given the C type of Royale's public headers
                // (super::abi); the pointer is used only while `library` is open.
                let s: Result<libloading::Symbol<'_, _>, _> =
                    unsafe { library.get($name.as_bytes()) };
                *s.map_err(|_| RoyaleError::Symbol {
                    path: path.to_owned(),
                    name: $name,
                })?
            }};
        }
        Ok(Api {
            path: path.to_owned(),
            create_with_code: sym!(symbols::MANAGER_CREATE_WITH_CODE),
            get_connected: sym!(symbols::MANAGER_GET_CONNECTED),
            create_camera: sym!(symbols::MANAGER_CREATE_CAMERA),
            destroy_manager: sym!(symbols::MANAGER_DESTROY),
            free_strings: sym!(symbols::FREE_STRING_ARRAY),
            status_string: sym!(symbols::STATUS_STRING),
            initialize: sym!(symbols::INITIALIZE),
            get_use_cases: sym!(symbols::GET_USE_CASES),
            set_use_case: sym!(symbols::SET_USE_CASE),
            set_exposure: sym!(symbols::SET_EXPOSURE),
            get_exposure_limits: sym!(symbols::GET_EXPOSURE_LIMITS),
            set_frame_rate: sym!(symbols::SET_FRAME_RATE),
            get_width: sym!(symbols::GET_WIDTH),
            get_height: sym!(symbols::GET_HEIGHT),
            get_lens: sym!(symbols::GET_LENS),
            free_lens: sym!(symbols::FREE_LENS),
            is_connected: sym!(symbols::IS_CONNECTED),
            get_access_level: sym!(symbols::GET_ACCESS_LEVEL),
            set_callback_data: sym!(symbols::SET_CALLBACK_DATA),
            register_data_listener: sym!(symbols::REGISTER_DATA_LISTENER),
            register_event_listener: sym!(symbols::REGISTER_EVENT_LISTENER),
            write_registers: sym!(symbols::WRITE_REGISTERS),
            start_capture: sym!(symbols::START_CAPTURE),
            stop_capture: sym!(symbols::STOP_CAPTURE),
            destroy_camera: sym!(symbols::DESTROY),
            library,
        })
    }

    /// Royale's own text for `status`.
    pub fn status_text(&self, status: Status) -> String {
        // SAFETY: the function returns a malloc'd NUL-terminated string or NULL; it is
        // copied and freed here, as the header says.
        unsafe {
            let p = (self.status_string)(status);
            if p.is_null() {
                return format!("status {status}");
            }
            let t = CStr::from_ptr(p).to_string_lossy().into_owned();
            free(p as *mut std::ffi::c_void);
            t
        }
    }

    /// `Ok` for status 0, else the status as an error naming `call`.
    pub fn check(&self, call: &'static str, status: Status) -> Result<(), RoyaleError> {
        if status == abi::SUCCESS {
            Ok(())
        } else {
            Err(RoyaleError::Status {
                call,
                status,
                text: self.status_text(status),
            })
        }
    }

    /// Take a Royale string array (`n` strings) into Rust and free it.
    ///
    /// # Safety
    /// `ids` must be NULL or an array of `n` strings this library returned.
    pub unsafe fn take_strings(&self, ids: *mut *mut c_char, n: u32) -> Vec<String> {
        if ids.is_null() {
            return Vec::new();
        }
        let out = (0..n as usize)
            .map(|i| CStr::from_ptr(*ids.add(i)).to_string_lossy().into_owned())
            .collect();
        (self.free_strings)(ids, n);
        out
    }
}

extern "C" {
    fn free(p: *mut std::ffi::c_void);
}

/// A C string of `s`, or an error naming what it is for when it holds a NUL.
pub fn c_string(what: &str, s: &str) -> Result<CString, RoyaleError> {
    CString::new(s).map_err(|_| RoyaleError::Invalid(format!("{what} holds a NUL byte")))
}
