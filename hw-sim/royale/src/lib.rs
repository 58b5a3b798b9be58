//! A simulated `libroyale.so`: pmd Royale's C API (the symbols and C types of its
//! public headers, [`abi`]) over the simulated world, so that pptof's `royale` backend is
//! tested as it would run against pmd's SDK.
//!
//! What it simulates:
//! - cameras: none until the host attaches a world (`pptof_sim_royale_attach`, a symbol
//!   pmd's library does not have), then that many; a process that cannot call it names the
//!   scene in `PPTOF_SIM_ROYALE_SCENE` (one camera, the delay held at 0);
//! - access levels from the activation code: `SIM-LEVEL2` gives raw data, `SIM-LEVEL3`
//!   registers too, anything else level 1;
//! - use cases `MODE_9_5FPS` (nine raw frames, the internal reference) and
//!   `PPTOF_EXTREF_5FPS` (two raw frames: tap A, then tap B, against the external reference
//!   the delayer drives); exposure 10..=10000 us, frame rates 1..=45;
//! - lens parameters from the scene's pinhole (no distortion), or a calibration that
//!   differs from it (`pptof_sim_royale_set("principal_x_mpx", N)` and `principal_y_mpx`
//!   move the principal point it reports by N thousandths of a pixel: a camera whose lens
//!   is not the scene's);
//! - a lens cap (`pptof_sim_royale_set("lens_capped", 1)`): no light reaches the sensor,
//!   each tap reads its black level, read noise and rounding only (a dark sweep);
//! - scenes that move (objects with `velocity_m_per_s`): each frame rendered with the
//!   objects where they are at the middle of its exposure, counted from the moment the
//!   world was attached or from `pptof_sim_royale_set("motion_epoch_us", T)` (board µs,
//!   set before attaching);
//! - frames rendered by the world at the delay the host's delay line held when each
//!   exposure began, delivered to the extended data listener on a capture thread of its own,
//!   at the frame rate;
//! - disconnects (`pptof_sim_royale_set("disconnect", 1)`): capture stops, the event
//!   listener hears of it, calls return 1026 until `reconnect`;
//! - the caller's rules: a call into the API from inside the data callback is counted as a
//!   violation (and refused with 4100), and every buffer is poisoned (0xDEAD) when the
//!   callback returns, so data used after it shows.

// Each exported function takes the pointers Royale's C API gives it, by that API's contract;
// they are checked for NULL and never kept.
#![allow(clippy::not_unsafe_ptr_arg_deref)]

pub mod abi;
mod capture;
mod device;

use abi::{ExtendedDataCallback, Status};
use hw_sim::world::World;
use std::cell::Cell;
use std::collections::BTreeMap;
use std::ffi::{c_char, CStr, CString};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

/// The value every sample is overwritten with once the callback has returned.
pub const POISON: u16 = 0xDEAD;

const USE_CASES: [&str; 2] = ["MODE_9_5FPS", "PPTOF_EXTREF_5FPS"];
const EXPOSURE_LIMITS_US: (u32, u32) = (10, 10_000);
const MAX_FRAME_RATE: u16 = 45;

/// The host's delay line: the delay (ps) in force at a time (us since the Unix epoch).
type DelayFn = extern "C" fn(i64) -> u32;

struct Attached {
    world: Arc<World>,
    seed: u64,
    delay: DelayFn,
    cameras: u32,
    /// A moving scene's epoch on the board's clock (µs since the Unix epoch, as the frames'
    /// timestamps): its objects are where the file puts them then.
    epoch_us: i64,
}

struct Camera {
    level: u32,
    initialized: bool,
    use_case: Option<&'static str>,
    exposure_us: u32,
    frame_rate: u16,
    raw: bool,
    listener: Option<ExtendedDataCallback>,
    events: Option<abi::EventCallback>,
    capture: Option<(Arc<AtomicBool>, std::thread::JoinHandle<()>)>,
}

#[derive(Default)]
struct State {
    attached: Option<Arc<Attached>>,
    managers: BTreeMap<u64, u32>,
    cameras: BTreeMap<u64, Camera>,
    next: u64,
}

static STATE: Mutex<State> = Mutex::new(State {
    attached: None,
    managers: BTreeMap::new(),
    cameras: BTreeMap::new(),
    next: 1,
});
static CONNECTED: AtomicBool = AtomicBool::new(true);
static VIOLATIONS: AtomicU64 = AtomicU64::new(0);
static FRAMES: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static IN_CALLBACK: Cell<bool> = const { Cell::new(false) };
}

fn state() -> MutexGuard<'static, State> {
    STATE.lock().unwrap_or_else(|e| e.into_inner())
}

/// The caller's first rule: no call into the API from inside the data callback.
fn from_callback() -> bool {
    let inside = IN_CALLBACK.with(|c| c.get());
    if inside {
        VIOLATIONS.fetch_add(1, Ordering::SeqCst);
    }
    inside
}

fn text(p: *const c_char) -> Option<String> {
    if p.is_null() {
        return None;
    }
    // SAFETY: the caller passes a NUL-terminated string, as the C API requires.
    Some(unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned())
}

/// Run `f` on camera `cam` if it exists, is connected and the call is not from inside the
/// callback.
fn with_camera(cam: u64, f: impl FnOnce(&mut Camera) -> Status) -> Status {
    if from_callback() {
        return abi::DEVICE_IS_BUSY;
    }
    if !CONNECTED.load(Ordering::SeqCst) {
        return abi::DISCONNECTED;
    }
    match state().cameras.get_mut(&cam) {
        Some(c) => f(c),
        None => abi::INVALID_VALUE,
    }
}

/// Attach the simulated world: the scene file, a seed, the host's delay line and the number
/// of cameras to report (0 leaves none connected). Returns 0, or 1027 if the scene does not
/// load (the reason on stderr).
#[no_mangle]
pub extern "C" fn pptof_sim_royale_attach(
    scene: *const c_char,
    seed: u64,
    delay: DelayFn,
    cameras: u32,
) -> Status {
    let Some(path) = text(scene) else {
        return abi::INVALID_VALUE;
    };
    let world = hw_sim::scene::SceneConfig::load(std::path::Path::new(&path))
        .map_err(|e| e.to_string())
        .and_then(|s| World::new(s).map_err(|e| e.to_string()));
    match world {
        Ok(world) => {
            let set = MOTION_EPOCH_US.load(Ordering::SeqCst);
            state().attached = Some(Arc::new(Attached {
                world: Arc::new(world),
                seed,
                delay,
                cameras,
                epoch_us: if set != 0 { set } else { capture::now_us() },
            }));
            CONNECTED.store(true, Ordering::SeqCst);
            abi::SUCCESS
        }
        Err(e) => {
            eprintln!("simulated libroyale: {path}: {e}");
            abi::INVALID_VALUE
        }
    }
}

/// How far the reported principal point is from the scene's, thousandths of a pixel.
static PRINCIPAL_OFFSET_MPX: [std::sync::atomic::AtomicI64; 2] = [
    std::sync::atomic::AtomicI64::new(0),
    std::sync::atomic::AtomicI64::new(0),
];

/// The reported principal point's offset from the scene's, pixels.
pub(crate) fn principal_offset_px() -> (f64, f64) {
    let g = |k: usize| PRINCIPAL_OFFSET_MPX[k].load(Ordering::SeqCst) as f64 * 1e-3;
    (g(0), g(1))
}

/// A moving scene's epoch for the next attach, board µs (0: the attach's own time).
static MOTION_EPOCH_US: std::sync::atomic::AtomicI64 = std::sync::atomic::AtomicI64::new(0);

/// Whether the lens is capped (no light on the sensor).
pub(crate) static LENS_CAPPED: AtomicBool = AtomicBool::new(false);

/// The simulation's knobs: `disconnect` (1 unplugs every camera), `reconnect`,
/// `principal_x_mpx` and `principal_y_mpx` (the lens it reports from then on),
/// `lens_capped` (1: no light reaches the sensor; 0: the scene again), `motion_epoch_us`
/// (a moving scene's epoch for the next attach; 0: the attach's time).
#[no_mangle]
pub extern "C" fn pptof_sim_royale_set(key: *const c_char, value: i64) -> Status {
    match text(key).as_deref() {
        Some("principal_x_mpx") => {
            PRINCIPAL_OFFSET_MPX[0].store(value, Ordering::SeqCst);
            abi::SUCCESS
        }
        Some("principal_y_mpx") => {
            PRINCIPAL_OFFSET_MPX[1].store(value, Ordering::SeqCst);
            abi::SUCCESS
        }
        Some("motion_epoch_us") => {
            MOTION_EPOCH_US.store(value, Ordering::SeqCst);
            abi::SUCCESS
        }
        Some("lens_capped") => {
            LENS_CAPPED.store(value != 0, Ordering::SeqCst);
            abi::SUCCESS
        }
        Some("disconnect") => {
            CONNECTED.store(false, Ordering::SeqCst);
            let mut s = state();
            for c in s.cameras.values_mut() {
                device::stop(c);
                if let Some(ev) = c.events {
                    let msg = CString::new("camera disconnected").expect("no NUL");
                    ev(3, msg.as_ptr());
                }
            }
            abi::SUCCESS
        }
        Some("reconnect") => {
            CONNECTED.store(true, Ordering::SeqCst);
            abi::SUCCESS
        }
        _ => abi::INVALID_VALUE,
    }
}

/// Calls made into the API from inside the data callback so far.
#[no_mangle]
pub extern "C" fn pptof_sim_royale_violations() -> u64 {
    VIOLATIONS.load(Ordering::SeqCst)
}

/// Frames delivered to data listeners so far.
#[no_mangle]
pub extern "C" fn pptof_sim_royale_frames() -> u64 {
    FRAMES.load(Ordering::SeqCst)
}

/// The delay line of a library attached from the environment: none, 0 ps.
extern "C" fn no_delay(_at_us: i64) -> u32 {
    0
}

#[no_mangle]
pub extern "C" fn royale_camera_manager_create_with_code(code: *const c_char) -> u64 {
    // A process that cannot call the attach hook (`pptof board --royale`) names the scene
    // in PPTOF_SIM_ROYALE_SCENE: one camera, no delayer.
    if state().attached.is_none() {
        if let Ok(scene) = std::env::var("PPTOF_SIM_ROYALE_SCENE") {
            if let Ok(scene) = CString::new(scene) {
                pptof_sim_royale_attach(scene.as_ptr(), 1, no_delay, 1);
            }
        }
    }
    let level = match text(code).as_deref() {
        Some("SIM-LEVEL2") => abi::ACCESS_LEVEL2,
        Some("SIM-LEVEL3") => abi::ACCESS_LEVEL3,
        _ => abi::ACCESS_LEVEL1,
    };
    let mut s = state();
    let h = s.next;
    s.next += 1;
    s.managers.insert(h, level);
    h
}

#[no_mangle]
pub extern "C" fn royale_camera_manager_destroy(mgr: u64) {
    state().managers.remove(&mgr);
}

/// The ids of the connected cameras (`n` set to their count), NULL when there are none.
#[no_mangle]
pub extern "C" fn royale_camera_manager_get_connected_cameras(
    mgr: u64,
    n: *mut u32,
) -> *mut *mut c_char {
    let s = state();
    let count = match (&s.attached, s.managers.contains_key(&mgr)) {
        (Some(a), true) if CONNECTED.load(Ordering::SeqCst) => a.cameras,
        _ => 0,
    };
    if !n.is_null() {
        // SAFETY: `n` points at the caller's uint32_t.
        unsafe { *n = count };
    }
    if count == 0 {
        return std::ptr::null_mut();
    }
    let ids: Vec<*mut c_char> = (0..count)
        .map(|i| {
            CString::new(format!("SIM-2877C-{i:04}"))
                .expect("no NUL")
                .into_raw()
        })
        .collect();
    Box::into_raw(ids.into_boxed_slice()) as *mut *mut c_char
}

#[no_mangle]
pub extern "C" fn royale_free_string_array(ids: *mut *mut c_char, n: u32) {
    if ids.is_null() {
        return;
    }
    // SAFETY: `ids` and `n` are what this library returned: a boxed slice of n CStrings.
    unsafe {
        let slice = Box::from_raw(std::ptr::slice_from_raw_parts_mut(ids, n as usize));
        for p in slice.iter() {
            drop(CString::from_raw(*p));
        }
    }
}

#[no_mangle]
pub extern "C" fn royale_camera_manager_create_camera(mgr: u64, id: *const c_char) -> u64 {
    let Some(id) = text(id) else { return 0 };
    let mut s = state();
    let (Some(&level), Some(a)) = (s.managers.get(&mgr), s.attached.clone()) else {
        return 0;
    };
    let index = id
        .strip_prefix("SIM-2877C-")
        .and_then(|k| k.parse::<u32>().ok());
    if index.is_none_or(|k| k >= a.cameras) {
        return 0;
    }
    let h = s.next;
    s.next += 1;
    s.cameras.insert(
        h,
        Camera {
            level,
            initialized: false,
            use_case: None,
            exposure_us: 1000,
            frame_rate: 5,
            raw: false,
            listener: None,
            events: None,
            capture: None,
        },
    );
    h
}

/// Royale's text for a status, to be freed with free().
#[no_mangle]
pub extern "C" fn royale_status_get_error_string(status: Status) -> *mut c_char {
    let t = match status {
        abi::SUCCESS => "Success",
        abi::RUNTIME_ERROR => "Runtime error",
        abi::DISCONNECTED => "The camera is disconnected",
        abi::INVALID_VALUE => "Invalid value",
        abi::TIMEOUT => "Timeout",
        abi::OUT_OF_BOUNDS => "Out of bounds",
        abi::DEVICE_IS_BUSY => "The device is busy",
        abi::USECASE_NOT_SUPPORTED => "The use case is not supported",
        abi::FRAMERATE_NOT_SUPPORTED => "The frame rate is not supported",
        abi::EXPOSURE_TIME_NOT_SUPPORTED => "The exposure time is not supported",
        abi::INSUFFICIENT_PRIVILEGES => "Insufficient privileges (access level)",
        _ => "Unknown status",
    };
    let c = CString::new(t).expect("no NUL");
    // The caller frees it with free(): copy into malloc'd memory.
    let bytes = c.as_bytes_with_nul();
    // SAFETY: malloc of the string's length, then a copy of exactly that many bytes.
    unsafe {
        let p = libc_malloc(bytes.len()) as *mut c_char;
        if !p.is_null() {
            std::ptr::copy_nonoverlapping(bytes.as_ptr() as *const c_char, p, bytes.len());
        }
        p
    }
}

extern "C" {
    #[link_name = "malloc"]
    fn libc_malloc(n: usize) -> *mut std::ffi::c_void;
}
