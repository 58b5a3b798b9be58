//! The simulated library's side of pmd Royale's C API ("CAPI", version 31000, Royale
//! 3.x): the C types its public headers give (the symbols are lib.rs's). pptof's backend has its own
//! copy (its `device::royale::abi`): as for every protocol here, each side implements
//! its own from the description, and their agreement is tested (tests/royale.rs).
//!
//! Names carry the version suffix of the Royale release that last changed them, and those
//! suffixed names are what the library exports. Every camera call returns a
//! [`Status`]; 0 is success.

use std::ffi::{c_char, c_void};

/// `royale_camera_status`: 0 on success, else one of the codes below.
pub type Status = u32;

pub const SUCCESS: Status = 0;
pub const RUNTIME_ERROR: Status = 1024;
pub const DISCONNECTED: Status = 1026;
pub const INVALID_VALUE: Status = 1027;
pub const TIMEOUT: Status = 1028;
pub const OUT_OF_BOUNDS: Status = 2050;
pub const DEVICE_IS_BUSY: Status = 4100;
pub const USECASE_NOT_SUPPORTED: Status = 5001;
pub const FRAMERATE_NOT_SUPPORTED: Status = 5002;
pub const EXPOSURE_TIME_NOT_SUPPORTED: Status = 5003;
pub const INSUFFICIENT_PRIVILEGES: Status = 5006;

/// `royale_callback_data`: what the data listener is given; raw only needs no processing
/// pipeline and no calibration.
pub const CB_DATA_RAW: u16 = 0x01;

/// Access levels (`royale_camera_access_level`): 1 is the default, 2 gives raw data, 3
/// register access; higher levels need an activation code.
pub const ACCESS_LEVEL1: u32 = 1;
pub const ACCESS_LEVEL2: u32 = 2;
pub const ACCESS_LEVEL3: u32 = 3;

/// `royale_raw_data`: one `uint16_t` image of `width` x `height` per raw frame, with the
/// frames' modulation frequencies, exposure times and phase angles. Valid only during the
/// callback that receives it.
#[repr(C)]
#[derive(Debug)]
pub struct RawData {
    /// Capture time of the first raw frame, microseconds.
    pub timestamp: i64,
    pub stream_id: u16,
    pub width: u16,
    pub height: u16,
    pub raw_data: *mut *mut u16,
    pub nr_raw_frames: u16,
    pub nr_data_per_raw_frame: u32,
    pub modulation_frequencies: *mut u32,
    pub nr_mod_frequencies: u32,
    pub exposure_times: *mut u32,
    pub nr_exposure_times: u32,
    pub illumination_temperature: f32,
    pub phase_angles: *mut u16,
    pub nr_phase_angles: u32,
    pub illumination_enabled: *mut u8,
    pub nr_illumination_enabled: u32,
}

/// `royale_extended_data`: what the extended data listener receives.
#[repr(C)]
#[derive(Debug)]
pub struct ExtendedData {
    pub has_depth_data: bool,
    pub has_intermediate_data: bool,
    pub has_raw_data: bool,
    pub depth_data: *mut c_void,
    pub intermediate_data: *mut c_void,
    pub raw_data: *mut RawData,
}

/// `royale_pair_float_float`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PairFloat {
    pub first: f32,
    pub second: f32,
}

/// `royale_vector_float`.
#[repr(C)]
#[derive(Debug)]
pub struct VectorFloat {
    pub values: *mut f32,
    pub nr_of_values: u32,
}

/// `royale_lens_parameters`: the pinhole and its distortion, pixels; freed with
/// `royale_free_lens_parameters`.
#[repr(C)]
#[derive(Debug)]
pub struct LensParameters {
    pub principal_point: PairFloat,
    pub focal_length: PairFloat,
    pub distortion_tangential: PairFloat,
    pub distortion_radial: VectorFloat,
}

/// `royale_pair_string_uint64`: a register write (name, value).
#[repr(C)]
#[derive(Debug)]
pub struct PairStringU64 {
    pub first: *mut c_char,
    pub second: u64,
}

/// The extended data listener: no user pointer, called on Royale's own thread.
pub type ExtendedDataCallback = extern "C" fn(*mut ExtendedData);
/// The event listener: (severity, text); the text is valid during the call.
pub type EventCallback = extern "C" fn(u32, *const c_char);
