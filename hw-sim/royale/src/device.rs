//! The camera device's calls: initialisation, use cases, exposure, frame rate, size, lens,
//! access level, listeners, register writes and capture.

use crate::abi::{self, ExtendedDataCallback, Status};
use crate::{
    from_callback, state, text, with_camera, Camera, CONNECTED, EXPOSURE_LIMITS_US, MAX_FRAME_RATE,
    USE_CASES,
};
use std::ffi::{c_char, CString};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

#[no_mangle]
pub extern "C" fn royale_camera_device_initialize_v210(cam: u64) -> Status {
    with_camera(cam, |c| {
        c.initialized = true;
        abi::SUCCESS
    })
}

/// The use cases' names (`names` set to a string array to free with
/// `royale_free_string_array`, `n` to their count).
#[no_mangle]
pub extern "C" fn royale_camera_device_get_use_cases_v220(
    cam: u64,
    names: *mut *mut *mut c_char,
    n: *mut u32,
) -> Status {
    with_camera(cam, |_| {
        if names.is_null() || n.is_null() {
            return abi::INVALID_VALUE;
        }
        let list: Vec<*mut c_char> = USE_CASES
            .iter()
            .map(|u| CString::new(*u).expect("no NUL").into_raw())
            .collect();
        // SAFETY: both pointers are the caller's, checked non-null.
        unsafe {
            *n = list.len() as u32;
            *names = Box::into_raw(list.into_boxed_slice()) as *mut *mut c_char;
        }
        abi::SUCCESS
    })
}

#[no_mangle]
pub extern "C" fn royale_camera_device_set_use_case_v210(cam: u64, name: *const c_char) -> Status {
    let name = text(name);
    with_camera(cam, |c| {
        if !c.initialized {
            return abi::RUNTIME_ERROR;
        }
        match USE_CASES.iter().find(|u| Some(**u) == name.as_deref()) {
            Some(u) => {
                c.use_case = Some(u);
                abi::SUCCESS
            }
            None => abi::USECASE_NOT_SUPPORTED,
        }
    })
}

#[no_mangle]
pub extern "C" fn royale_camera_device_get_exposure_limits_v300(
    cam: u64,
    _stream: u16,
    lower: *mut u32,
    upper: *mut u32,
) -> Status {
    with_camera(cam, |_| {
        if lower.is_null() || upper.is_null() {
            return abi::INVALID_VALUE;
        }
        // SAFETY: the caller's pointers, checked non-null.
        unsafe {
            *lower = EXPOSURE_LIMITS_US.0;
            *upper = EXPOSURE_LIMITS_US.1;
        }
        abi::SUCCESS
    })
}

#[no_mangle]
pub extern "C" fn royale_camera_device_set_exposure_time_v300(
    cam: u64,
    _stream: u16,
    us: u32,
) -> Status {
    with_camera(cam, |c| {
        if !(EXPOSURE_LIMITS_US.0..=EXPOSURE_LIMITS_US.1).contains(&us) {
            return abi::EXPOSURE_TIME_NOT_SUPPORTED;
        }
        c.exposure_us = us;
        abi::SUCCESS
    })
}

#[no_mangle]
pub extern "C" fn royale_camera_device_set_frame_rate_v210(cam: u64, fps: u16) -> Status {
    with_camera(cam, |c| {
        if !(1..=MAX_FRAME_RATE).contains(&fps) {
            return abi::FRAMERATE_NOT_SUPPORTED;
        }
        c.frame_rate = fps;
        abi::SUCCESS
    })
}

fn size() -> Option<(u16, u16)> {
    let a = state().attached.clone()?;
    let p = &a.world.pixels;
    Some((p.width as u16, p.height as u16))
}

#[no_mangle]
pub extern "C" fn royale_camera_device_get_max_sensor_width_v220(cam: u64, w: *mut u16) -> Status {
    let Some((width, _)) = size() else {
        return abi::RUNTIME_ERROR;
    };
    with_camera(cam, |_| {
        if w.is_null() {
            return abi::INVALID_VALUE;
        }
        // SAFETY: the caller's pointer, checked non-null.
        unsafe { *w = width };
        abi::SUCCESS
    })
}

#[no_mangle]
pub extern "C" fn royale_camera_device_get_max_sensor_height_v220(cam: u64, h: *mut u16) -> Status {
    let Some((_, height)) = size() else {
        return abi::RUNTIME_ERROR;
    };
    with_camera(cam, |_| {
        if h.is_null() {
            return abi::INVALID_VALUE;
        }
        // SAFETY: the caller's pointer, checked non-null.
        unsafe { *h = height };
        abi::SUCCESS
    })
}

/// The scene camera's pinhole in pixels, no distortion (two zero radial terms), its
/// principal point moved by the `principal_*_mpx` knobs.
#[no_mangle]
pub extern "C" fn royale_camera_device_get_lens_parameters_v210(
    cam: u64,
    out: *mut abi::LensParameters,
) -> Status {
    let Some(a) = state().attached.clone() else {
        return abi::RUNTIME_ERROR;
    };
    with_camera(cam, |_| {
        if out.is_null() {
            return abi::INVALID_VALUE;
        }
        let cam = &a.world.camera;
        let (dx, dy) = crate::principal_offset_px();
        let radial = Box::into_raw(vec![0.0f32; 2].into_boxed_slice()) as *mut f32;
        // SAFETY: the caller's struct, checked non-null.
        unsafe {
            *out = abi::LensParameters {
                // Pixel centres at integers from 0 (the scene counts pixel edges).
                principal_point: abi::PairFloat {
                    first: (cam.principal_point.0 - 0.5 + dx) as f32,
                    second: (cam.principal_point.1 - 0.5 + dy) as f32,
                },
                focal_length: abi::PairFloat {
                    first: (cam.focal_length / cam.pitch.0) as f32,
                    second: (cam.focal_length / cam.pitch.1) as f32,
                },
                distortion_tangential: abi::PairFloat::default(),
                distortion_radial: abi::VectorFloat {
                    values: radial,
                    nr_of_values: 2,
                },
            };
        }
        abi::SUCCESS
    })
}

#[no_mangle]
pub extern "C" fn royale_free_lens_parameters(p: *mut abi::LensParameters) {
    if p.is_null() {
        return;
    }
    // SAFETY: the radial terms are the boxed slice this library made.
    unsafe {
        let v = &mut (*p).distortion_radial;
        if !v.values.is_null() {
            drop(Box::from_raw(std::ptr::slice_from_raw_parts_mut(
                v.values,
                v.nr_of_values as usize,
            )));
            v.values = std::ptr::null_mut();
        }
    }
}

#[no_mangle]
pub extern "C" fn royale_camera_device_is_connected_v220(cam: u64, out: *mut bool) -> Status {
    if out.is_null() || from_callback() {
        return abi::INVALID_VALUE;
    }
    let known = state().cameras.contains_key(&cam);
    // SAFETY: the caller's pointer, checked non-null.
    unsafe { *out = known && CONNECTED.load(Ordering::SeqCst) };
    abi::SUCCESS
}

#[no_mangle]
pub extern "C" fn royale_camera_device_get_access_level_v220(cam: u64, out: *mut u32) -> Status {
    with_camera(cam, |c| {
        if out.is_null() {
            return abi::INVALID_VALUE;
        }
        // SAFETY: the caller's pointer, checked non-null.
        unsafe { *out = c.level };
        abi::SUCCESS
    })
}

#[no_mangle]
pub extern "C" fn royale_camera_device_set_callback_data_v210(cam: u64, what: u16) -> Status {
    with_camera(cam, |c| {
        if what == abi::CB_DATA_RAW && c.level < abi::ACCESS_LEVEL2 {
            return abi::INSUFFICIENT_PRIVILEGES;
        }
        c.raw = what == abi::CB_DATA_RAW;
        abi::SUCCESS
    })
}

#[no_mangle]
pub extern "C" fn royale_camera_device_register_extended_data_listener_v210(
    cam: u64,
    cb: Option<ExtendedDataCallback>,
) -> Status {
    with_camera(cam, |c| {
        c.listener = cb;
        abi::SUCCESS
    })
}

#[no_mangle]
pub extern "C" fn royale_camera_device_register_event_listener_v210(
    cam: u64,
    cb: Option<abi::EventCallback>,
) -> Status {
    with_camera(cam, |c| {
        c.events = cb;
        abi::SUCCESS
    })
}

#[no_mangle]
pub extern "C" fn royale_camera_device_write_registers_v210(
    cam: u64,
    regs: *mut *mut abi::PairStringU64,
    n: u32,
) -> Status {
    with_camera(cam, |c| {
        if c.level < abi::ACCESS_LEVEL3 {
            return abi::INSUFFICIENT_PRIVILEGES;
        }
        if regs.is_null() && n > 0 {
            return abi::INVALID_VALUE;
        }
        abi::SUCCESS
    })
}

#[no_mangle]
pub extern "C" fn royale_camera_device_start_capture_v210(cam: u64) -> Status {
    let Some(a) = state().attached.clone() else {
        return abi::RUNTIME_ERROR;
    };
    with_camera(cam, |c| {
        if c.capture.is_some() {
            return abi::SUCCESS;
        }
        let (Some(listener), Some(use_case)) = (c.listener, c.use_case) else {
            return abi::RUNTIME_ERROR;
        };
        if !c.raw {
            // No processing pipeline is simulated: raw data is all there is.
            return abi::RUNTIME_ERROR;
        }
        let run = Arc::new(AtomicBool::new(true));
        let params = (c.exposure_us, c.frame_rate, use_case);
        let flag = run.clone();
        let t = std::thread::Builder::new()
            .name("royale-sim capture".into())
            .spawn(move || crate::capture::capture(&a, &flag, params, listener))
            .expect("a capture thread");
        c.capture = Some((run, t));
        abi::SUCCESS
    })
}

pub(crate) fn stop(c: &mut Camera) {
    if let Some((run, t)) = c.capture.take() {
        run.store(false, Ordering::SeqCst);
        let _ = t.join();
    }
}

#[no_mangle]
pub extern "C" fn royale_camera_device_stop_capture_v210(cam: u64) -> Status {
    if from_callback() {
        return abi::DEVICE_IS_BUSY;
    }
    // Stopping joins the capture thread; take it out of the state first so that a
    // callback in flight is not waiting on the lock.
    let capture = state().cameras.get_mut(&cam).map(|c| c.capture.take());
    match capture {
        Some(Some((run, t))) => {
            run.store(false, Ordering::SeqCst);
            let _ = t.join();
            abi::SUCCESS
        }
        Some(None) => abi::SUCCESS,
        None => abi::INVALID_VALUE,
    }
}

#[no_mangle]
pub extern "C" fn royale_camera_device_destroy_v210(cam: u64) {
    let _ = royale_camera_device_stop_capture_v210(cam);
    state().cameras.remove(&cam);
}
