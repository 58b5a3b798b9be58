//! The pmd Royale backend: an IRS2877C through pmd's own SDK (`libroyale.so`, loaded at
//! run time), for labs that own the evaluation kit and its SDK.
//!
//! Frames come through Royale's extended data listener with raw data only. The callback
//! has no user pointer and runs on Royale's thread with data valid only during the call,
//! so it finds the open camera in one static slot (one Royale camera per process), copies
//! the use case's two raw frames (tap A and tap B, by their indices in the use case:
//! [`Settings::a_frame`], [`Settings::b_frame`]) into buffers taken from a pool filled when
//! capture starts, and hands them over through a bounded channel. A frame that finds no
//! free buffer is a counted drop; the callback allocates nothing.

pub mod abi;
pub mod api;
mod lens;
mod survey;

use crate::device::pmd::camera::Camera;
use crate::device::pmd::driver::BoardError;
use crate::device::pmd::protocol::{RawFrame, FLAG_EXTERNAL_REFERENCE};
use abi::ExtendedData;
pub use api::{Api, RoyaleError};
use crossbeam_channel::{bounded, Receiver, Sender};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
pub use survey::{survey, Found};

/// What the backend is configured with (`[royale]` in the daemon's config). Its `Debug`
/// leaves the activation code out.
#[derive(Clone)]
pub struct Settings {
    pub library: PathBuf,
    /// Royale's activation code (level 2 for raw data); never logged.
    pub activation_code: Option<String>,
    /// The camera to open; the first connected one when `None`.
    pub camera_id: Option<String>,
    pub use_case: String,
    /// Raw frames of the use case carrying tap A and tap B.
    pub a_frame: usize,
    pub b_frame: usize,
    /// Register writes applied after the use case (name, value), for firmware that takes
    /// the external reference through registers.
    pub registers: Vec<(String, u64)>,
    /// Frame buffers between Royale's thread and the acquisition.
    pub buffers: usize,
}

impl std::fmt::Debug for Settings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Settings")
            .field("library", &self.library)
            .field(
                "activation_code",
                &self.activation_code.as_ref().map(|_| "(set, not shown)"),
            )
            .field("camera_id", &self.camera_id)
            .field("use_case", &self.use_case)
            .field("a_frame", &self.a_frame)
            .field("b_frame", &self.b_frame)
            .field("registers", &self.registers)
            .field("buffers", &self.buffers)
            .finish()
    }
}

/// The SDK's usual install locations, tried in order when `[royale] library` is not set.
pub const DEFAULT_LIBRARIES: [&str; 3] = [
    "/opt/royale/bin/libroyale.so",
    "/usr/local/lib/libroyale.so",
    "libroyale.so",
];

/// The library to load: `configured`, else the first of [`DEFAULT_LIBRARIES`] that
/// exists, else the bare name for the loader's search path.
pub fn library_path(configured: Option<&std::path::Path>) -> PathBuf {
    if let Some(p) = configured {
        return p.to_owned();
    }
    DEFAULT_LIBRARIES
        .iter()
        .map(std::path::Path::new)
        .find(|p| p.is_absolute() && p.is_file())
        .unwrap_or(std::path::Path::new(
            DEFAULT_LIBRARIES[DEFAULT_LIBRARIES.len() - 1],
        ))
        .to_owned()
}

/// One frame's buffers, pooled.
struct Buffer {
    a: Vec<u16>,
    b: Vec<u16>,
    /// The frame's place among all Royale delivered: a gap is a frame lost here, counted
    /// by the acquisition as the board's drops are.
    sequence: u32,
    timestamp_us: i64,
    exposure_us: u32,
}

/// The open camera's side of the callback: the pool, the hand-over and the counts.
struct Slot {
    free: Receiver<Buffer>,
    full: Sender<Buffer>,
    frames: (usize, usize),
    pixels: usize,
    counts: Arc<Counts>,
}

/// What the callback saw, for the acquisition and the tests.
#[derive(Debug, Default)]
pub struct Counts {
    /// Callbacks so far (every frame Royale delivered).
    pub seen: AtomicU64,
    /// Frames copied and handed over.
    pub delivered: AtomicU64,
    /// Frames that found no free buffer.
    pub dropped: AtomicU64,
    /// Callbacks without raw data of the expected shape.
    pub malformed: AtomicU64,
    /// Raw frames per frame of the use case, as the last callback with raw data said.
    pub raw_frames: AtomicU64,
}

/// Why the last malformed callback was refused, in words (read when frames stop coming).
static MALFORMED: Mutex<Option<String>> = Mutex::new(None);

/// Count a malformed callback and keep why.
fn malformed(counts: &Counts, why: impl FnOnce() -> String) {
    counts.malformed.fetch_add(1, Ordering::Relaxed);
    *MALFORMED.lock().unwrap_or_else(|e| e.into_inner()) = Some(why());
}

static SLOT: Mutex<Option<Slot>> = Mutex::new(None);

/// Royale's last event of error severity or worse (a disconnect, say), taken by the next
/// [`RoyaleCamera::next_frame`] as its error.
static FAILED: Mutex<Option<String>> = Mutex::new(None);

/// Royale's event severities at and above which the camera is taken as lost.
const EVENT_ERROR: u32 = 2;

/// Royale's event listener: log every event; an error or worse ends the wait for frames.
extern "C" fn on_event(severity: u32, text: *const std::ffi::c_char) {
    let text = if text.is_null() {
        String::from("(no text)")
    } else {
        // SAFETY: Royale passes a NUL-terminated text valid during the call.
        unsafe { std::ffi::CStr::from_ptr(text) }
            .to_string_lossy()
            .into_owned()
    };
    if severity >= EVENT_ERROR {
        tracing::warn!("Royale event (severity {severity}): {text}");
        *FAILED.lock().unwrap_or_else(|e| e.into_inner()) = Some(text);
    } else {
        tracing::info!("Royale event (severity {severity}): {text}");
    }
}

/// Royale's data listener: copy the two tap frames out, hand them over.
extern "C" fn on_data(data: *mut ExtendedData) {
    let guard = SLOT.lock().unwrap_or_else(|e| e.into_inner());
    let Some(slot) = guard.as_ref() else { return };
    let sequence = slot.counts.seen.fetch_add(1, Ordering::Relaxed) as u32;
    // SAFETY: Royale passes a valid extended-data pointer for the duration of the call;
    // every pointer inside is checked before it is read, and nothing is kept past return.
    let raw = unsafe {
        match data.as_ref() {
            Some(d) if d.has_raw_data && !d.raw_data.is_null() => &*d.raw_data,
            _ => {
                malformed(&slot.counts, || "Royale's frames carry no raw data".into());
                return;
            }
        }
    };
    let (fa, fb) = slot.frames;
    let n = raw.width as usize * raw.height as usize;
    slot.counts
        .raw_frames
        .store(raw.nr_raw_frames as u64, Ordering::Relaxed);
    if raw.raw_data.is_null() || fa.max(fb) >= raw.nr_raw_frames as usize {
        let k = raw.nr_raw_frames;
        malformed(&slot.counts, || {
            format!(
                "the use case's frames hold {k} raw frames (0 to {}), and [royale] a_frame = \
                 {fa}, b_frame = {fb}",
                k.saturating_sub(1)
            )
        });
        return;
    }
    if n != slot.pixels {
        let (w, h) = (raw.width, raw.height);
        malformed(&slot.counts, || {
            format!(
                "raw frames of {w} x {h} pixels, {} pixels the camera said it has",
                slot.pixels
            )
        });
        return;
    }
    // SAFETY: raw_data holds nr_raw_frames pointers (fa and fb are below that count).
    let (pa, pb) = unsafe { (*raw.raw_data.add(fa), *raw.raw_data.add(fb)) };
    if pa.is_null() || pb.is_null() {
        malformed(&slot.counts, || {
            "a tap's raw frame is a null pointer".into()
        });
        return;
    }
    let Ok(mut buf) = slot.free.try_recv() else {
        slot.counts.dropped.fetch_add(1, Ordering::Relaxed);
        return;
    };
    // SAFETY: each plane holds width x height samples, valid during the call.
    unsafe {
        buf.a.copy_from_slice(std::slice::from_raw_parts(pa, n));
        buf.b.copy_from_slice(std::slice::from_raw_parts(pb, n));
        buf.exposure_us = if raw.exposure_times.is_null() || raw.nr_exposure_times as usize <= fa {
            0
        } else {
            *raw.exposure_times.add(fa)
        };
    }
    buf.timestamp_us = raw.timestamp;
    buf.sequence = sequence;
    if slot.full.try_send(buf).is_ok() {
        slot.counts.delivered.fetch_add(1, Ordering::Relaxed);
    }
}

/// An open Royale camera as the acquisition's [`Camera`].
pub struct RoyaleCamera {
    api: Arc<Api>,
    manager: u64,
    camera: u64,
    pub id: String,
    pub use_cases: Vec<String>,
    width: usize,
    height: usize,
    settings: Settings,
    full: Option<Receiver<Buffer>>,
    free: Option<Sender<Buffer>>,
    pub counts: Arc<Counts>,
    capturing: bool,
}

impl RoyaleCamera {
    /// Open the library and the configured camera, set the use case and the register
    /// writes, and check that raw data is allowed.
    pub fn open(settings: Settings) -> Result<RoyaleCamera, RoyaleError> {
        let api = Arc::new(Api::load(&settings.library)?);
        let code = api::c_string(
            "the activation code",
            settings.activation_code.as_deref().unwrap_or(""),
        )?;
        // SAFETY: the function takes a NUL-terminated code and returns a handle or 0.
        let manager = unsafe { (api.create_with_code)(code.as_ptr()) };
        if manager == 0 {
            return Err(RoyaleError::Manager);
        }
        let mut cam = RoyaleCamera {
            api: api.clone(),
            manager,
            camera: 0,
            id: String::new(),
            use_cases: Vec::new(),
            width: 0,
            height: 0,
            settings: settings.clone(),
            full: None,
            free: None,
            counts: Arc::new(Counts::default()),
            capturing: false,
        };
        let mut n = 0u32;
        // SAFETY: the manager is open; the array is taken and freed by take_strings.
        let ids = unsafe {
            let p = (api.get_connected)(manager, &mut n);
            api.take_strings(p, n)
        };
        let id = match &settings.camera_id {
            None => ids.first().cloned().ok_or(RoyaleError::NoCamera)?,
            Some(want) if ids.contains(want) => want.clone(),
            Some(want) if ids.is_empty() => {
                let _ = want;
                return Err(RoyaleError::NoCamera);
            }
            Some(want) => {
                return Err(RoyaleError::CameraNotFound {
                    wanted: want.clone(),
                    connected: ids.join(", "),
                })
            }
        };
        let cid = api::c_string("the camera id", &id)?;
        // SAFETY: an open manager and a NUL-terminated id.
        cam.camera = unsafe { (api.create_camera)(manager, cid.as_ptr()) };
        if cam.camera == 0 {
            return Err(RoyaleError::Open(id));
        }
        cam.id = id;
        let c = cam.camera;
        // SAFETY (the calls below): an open camera handle and pointers to locals.
        unsafe {
            api.check("initialize", (api.initialize)(c))?;
            let mut level = 0u32;
            api.check("get_access_level", (api.get_access_level)(c, &mut level))?;
            if level < abi::ACCESS_LEVEL2 {
                return Err(RoyaleError::AccessLevel(level));
            }
            let (mut names, mut n) = (std::ptr::null_mut(), 0u32);
            api.check("get_use_cases", (api.get_use_cases)(c, &mut names, &mut n))?;
            cam.use_cases = api.take_strings(names, n);
            if !cam.use_cases.contains(&settings.use_case) {
                return Err(RoyaleError::UseCase {
                    wanted: settings.use_case.clone(),
                    available: cam.use_cases.join(", "),
                });
            }
            let uc = api::c_string("the use case", &settings.use_case)?;
            api.check("set_use_case", (api.set_use_case)(c, uc.as_ptr()))?;
            if !settings.registers.is_empty() {
                let names: Vec<std::ffi::CString> = settings
                    .registers
                    .iter()
                    .map(|(name, _)| api::c_string("a register name", name))
                    .collect::<Result<_, _>>()?;
                let mut pairs: Vec<abi::PairStringU64> = names
                    .iter()
                    .zip(&settings.registers)
                    .map(|(n, (_, v))| abi::PairStringU64 {
                        first: n.as_ptr() as *mut _,
                        second: *v,
                    })
                    .collect();
                let mut ptrs: Vec<*mut abi::PairStringU64> =
                    pairs.iter_mut().map(|p| p as *mut _).collect();
                api.check(
                    "write_registers",
                    (api.write_registers)(c, ptrs.as_mut_ptr(), ptrs.len() as u32),
                )?;
            }
            let (mut w, mut h) = (0u16, 0u16);
            api.check("get_max_sensor_width", (api.get_width)(c, &mut w))?;
            api.check("get_max_sensor_height", (api.get_height)(c, &mut h))?;
            cam.width = w as usize;
            cam.height = h as usize;
            api.check(
                "set_callback_data",
                (api.set_callback_data)(c, abi::CB_DATA_RAW),
            )?;
        }
        Ok(cam)
    }

    /// The raw frames per frame of the use case: capture until Royale's first frame
    /// (within `timeout`), then stop. Royale says it only in its frames.
    pub fn raw_frames_per_frame(&mut self, timeout: Duration) -> Result<usize, BoardError> {
        let seen = self.counts.seen.load(Ordering::Relaxed);
        Camera::start(self)?;
        let deadline = std::time::Instant::now() + timeout;
        while self.counts.seen.load(Ordering::Relaxed) == seen
            && std::time::Instant::now() < deadline
        {
            std::thread::sleep(Duration::from_millis(5));
        }
        let got = self.counts.seen.load(Ordering::Relaxed) > seen;
        Camera::stop(self)?;
        if !got {
            return Err(BoardError::NoFrame(timeout));
        }
        Ok(self.counts.raw_frames.load(Ordering::Relaxed) as usize)
    }

    /// Whether Royale still sees the camera.
    pub fn is_connected(&self) -> bool {
        let mut on = false;
        // SAFETY: an open camera handle and a local.
        let s = unsafe { (self.api.is_connected)(self.camera, &mut on) };
        s == abi::SUCCESS && on
    }

    fn release_slot(&mut self) {
        *SLOT.lock().unwrap_or_else(|e| e.into_inner()) = None;
        self.full = None;
        self.free = None;
    }
}

fn status_error(e: RoyaleError) -> BoardError {
    BoardError::Capture(e.to_string())
}

impl Camera for RoyaleCamera {
    fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    fn configure(&mut self, exposure_us: u32, frame_rate_hz: f64) -> Result<(), BoardError> {
        let api = &self.api;
        let (mut lo, mut hi) = (0u32, 0u32);
        // SAFETY: an open camera handle and locals.
        unsafe {
            api.check(
                "get_exposure_limits",
                (api.get_exposure_limits)(self.camera, 0, &mut lo, &mut hi),
            )
            .map_err(status_error)?;
            if !(lo..=hi).contains(&exposure_us) {
                return Err(status_error(RoyaleError::Exposure {
                    value: exposure_us,
                    lo,
                    hi,
                }));
            }
            api.check(
                "set_exposure_time",
                (api.set_exposure)(self.camera, 0, exposure_us),
            )
            .map_err(status_error)?;
            let fps = frame_rate_hz.round().clamp(1.0, u16::MAX as f64) as u16;
            api.check("set_frame_rate", (api.set_frame_rate)(self.camera, fps))
                .map_err(status_error)?;
        }
        Ok(())
    }

    fn exposure_limits_us(&mut self) -> Option<(u32, u32)> {
        let api = &self.api;
        let (mut lo, mut hi) = (0u32, 0u32);
        // SAFETY: an open camera handle and locals.
        let ok = unsafe {
            api.check(
                "get_exposure_limits",
                (api.get_exposure_limits)(self.camera, 0, &mut lo, &mut hi),
            )
        };
        (ok.is_ok() && lo <= hi).then_some((lo, hi))
    }

    fn start(&mut self) -> Result<(), BoardError> {
        if self.capturing {
            return Ok(());
        }
        let n = self.width * self.height;
        let k = self.settings.buffers.max(1);
        let (free_tx, free_rx) = bounded(k);
        let (full_tx, full_rx) = bounded(k);
        for _ in 0..k {
            let _ = free_tx.send(Buffer {
                a: vec![0; n],
                b: vec![0; n],
                sequence: 0,
                timestamp_us: 0,
                exposure_us: 0,
            });
        }
        {
            let mut slot = SLOT.lock().unwrap_or_else(|e| e.into_inner());
            if slot.is_some() {
                return Err(BoardError::Capture(
                    "another Royale camera is capturing in this process (one at a time)".into(),
                ));
            }
            *FAILED.lock().unwrap_or_else(|e| e.into_inner()) = None;
            *slot = Some(Slot {
                free: free_rx,
                full: full_tx,
                frames: (self.settings.a_frame, self.settings.b_frame),
                pixels: n,
                counts: self.counts.clone(),
            });
        }
        self.full = Some(full_rx);
        self.free = Some(free_tx);
        let api = self.api.clone();
        // SAFETY: an open camera handle; the listener is a plain C function.
        let r = unsafe {
            api.check(
                "register_data_listener",
                (api.register_data_listener)(self.camera, Some(on_data)),
            )
            .and_then(|_| {
                api.check(
                    "register_event_listener",
                    (api.register_event_listener)(self.camera, Some(on_event)),
                )
            })
            .and_then(|_| api.check("start_capture", (api.start_capture)(self.camera)))
        };
        if let Err(e) = r {
            self.release_slot();
            return Err(status_error(e));
        }
        self.capturing = true;
        Ok(())
    }

    fn stop(&mut self) -> Result<(), BoardError> {
        if !self.capturing {
            return Ok(());
        }
        // SAFETY: an open camera handle.
        let s = unsafe { (self.api.stop_capture)(self.camera) };
        self.capturing = false;
        self.release_slot();
        self.api.check("stop_capture", s).map_err(status_error)
    }

    fn next_frame(&mut self, timeout: Duration) -> Result<RawFrame, BoardError> {
        let full = self
            .full
            .as_ref()
            .ok_or_else(|| BoardError::Capture("capture is not started".into()))?;
        // Frames already handed over come first; then an error event ends the wait at once
        // rather than after the timeout.
        let deadline = std::time::Instant::now() + timeout;
        let malformed_before = self.counts.malformed.load(Ordering::Relaxed);
        let buf = loop {
            if let Ok(b) = full.try_recv() {
                break b;
            }
            if let Some(text) = FAILED.lock().unwrap_or_else(|e| e.into_inner()).take() {
                return Err(BoardError::Capture(format!("Royale: {text}")));
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                // Frames that came but could not be used are not "no frame": say why.
                let bad = self.counts.malformed.load(Ordering::Relaxed) - malformed_before;
                if bad > 0 {
                    let why = MALFORMED.lock().unwrap_or_else(|e| e.into_inner()).clone();
                    return Err(BoardError::Capture(format!(
                        "no usable frame within {timeout:?}: Royale delivered {bad}, none \
                         usable: {}",
                        why.unwrap_or_default()
                    )));
                }
                return Err(BoardError::NoFrame(timeout));
            }
            match full.recv_timeout(left.min(Duration::from_millis(50))) {
                Ok(b) => break b,
                Err(_) => continue,
            }
        };
        let frame = RawFrame {
            sequence: buf.sequence,
            timestamp_us: buf.timestamp_us.max(0) as u64,
            flags: FLAG_EXTERNAL_REFERENCE,
            width: self.width,
            height: self.height,
            exposure_us: buf.exposure_us,
            tap_a: buf.a.clone(),
            tap_b: buf.b.clone(),
            metadata: Vec::new(),
        };
        if let Some(free) = &self.free {
            let _ = free.try_send(buf);
        }
        Ok(frame)
    }
}

impl Drop for RoyaleCamera {
    fn drop(&mut self) {
        let _ = Camera::stop(self);
        // SAFETY: handles this camera opened, destroyed once.
        unsafe {
            if self.camera != 0 {
                (self.api.destroy_camera)(self.camera);
            }
            (self.api.destroy_manager)(self.manager);
        }
    }
}
