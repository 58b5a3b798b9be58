//! The capture thread: one frame per frame period, rendered at the delay the host's line
//! held when its exposure began, handed to the listener and poisoned when it returns.

use crate::abi::{self, ExtendedDataCallback};
use crate::{Attached, FRAMES, IN_CALLBACK, LENS_CAPPED, POISON};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

pub(crate) fn now_us() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as i64)
}

/// The capture thread: one frame per frame period, rendered at the delay the host's line
/// held when its exposure began, handed to `listener` and poisoned when it returns.
pub(crate) fn capture(
    a: &Attached,
    run: &AtomicBool,
    (exposure_us, fps, use_case): (u32, u16, &'static str),
    listener: ExtendedDataCallback,
) {
    let world = &a.world;
    let (w, h) = (world.pixels.width, world.pixels.height);
    let n = w * h;
    let mut renderer = world.renderer(0.0, 50e-9);
    // A moving scene's surfaces change their delays: tabulated with 2 ns to spare, and
    // again whenever a frame's leave that.
    let moving = world.moving();
    let sensor = hw_sim::pixel::Sensor {
        exposure_s: exposure_us as f64 * 1e-6,
        ..world.sensor.clone()
    };
    let frames = if use_case == "PPTOF_EXTREF_5FPS" {
        2
    } else {
        9
    };
    let mut planes: Vec<Vec<u16>> = vec![vec![0; n]; frames];
    let (mut ta, mut tb) = (vec![0.0; n], vec![0.0; n]);
    let mut mods = vec![0u32; frames];
    let mut exps = vec![0u32; frames];
    let mut phases: Vec<u16> = (0..frames).map(|k| (k * 180) as u16 % 360).collect();
    let mut lit = vec![0u8; frames];
    let period = Duration::from_secs_f64(1.0 / fps.max(1) as f64);
    let mut next = Instant::now();
    let mut seq = 0u64;
    while run.load(Ordering::SeqCst) {
        let began = now_us();
        let delay_ps = (a.delay)(began);
        let seed = a.seed ^ seq.wrapping_mul(0x9E37_79B9_7F4A_7C15);
        if LENS_CAPPED.load(Ordering::SeqCst) {
            // No light: each tap its black level, read noise and rounding.
            let mut rng = pptof_base::rng::Rng::new(seed);
            for (a, b) in ta.iter_mut().zip(tb.iter_mut()) {
                *a = sensor.read_tap(0.0, &mut rng);
                *b = sensor.read_tap(0.0, &mut rng);
            }
        } else if moving {
            let mid_us = began + exposure_us as i64 / 2;
            let pixels = world.pixels_at((mid_us - a.epoch_us) as f64 * 1e-6);
            if !renderer.covers(&pixels) {
                renderer = world.renderer_for(&pixels, 0.0, 50e-9, 2e-9);
            }
            world.render_taps_from(
                &pixels,
                &renderer,
                delay_ps as f64 * 1e-12,
                &sensor,
                seed,
                (&mut ta, &mut tb),
            );
        } else {
            world.render_taps(
                &renderer,
                delay_ps as f64 * 1e-12,
                &sensor,
                seed,
                &mut ta,
                &mut tb,
            );
        }
        exps.fill(exposure_us);
        let tap = |v: f64| v.clamp(0.0, 4095.0) as u16;
        if frames == 2 {
            for i in 0..n {
                planes[0][i] = tap(ta[i]);
                planes[1][i] = tap(tb[i]);
            }
        } else {
            // The internal reference demodulates nothing from the lamp: the difference
            // of the taps about the 12-bit midpoint, 2048.
            for p in planes.iter_mut() {
                p.fill(2048);
            }
        }
        let mut ptrs: Vec<*mut u16> = planes.iter_mut().map(|p| p.as_mut_ptr()).collect();
        let mut raw = abi::RawData {
            timestamp: began,
            stream_id: 0,
            width: w as u16,
            height: h as u16,
            raw_data: ptrs.as_mut_ptr(),
            nr_raw_frames: frames as u16,
            nr_data_per_raw_frame: n as u32,
            modulation_frequencies: mods.as_mut_ptr(),
            nr_mod_frequencies: frames as u32,
            exposure_times: exps.as_mut_ptr(),
            nr_exposure_times: frames as u32,
            illumination_temperature: 30.0,
            phase_angles: phases.as_mut_ptr(),
            nr_phase_angles: frames as u32,
            illumination_enabled: lit.as_mut_ptr(),
            nr_illumination_enabled: frames as u32,
        };
        let mut data = abi::ExtendedData {
            has_depth_data: false,
            has_intermediate_data: false,
            has_raw_data: true,
            depth_data: std::ptr::null_mut(),
            intermediate_data: std::ptr::null_mut(),
            raw_data: &mut raw,
        };
        IN_CALLBACK.with(|c| c.set(true));
        listener(&mut data);
        IN_CALLBACK.with(|c| c.set(false));
        FRAMES.fetch_add(1, Ordering::SeqCst);
        // The data was valid only during the call.
        for p in planes.iter_mut() {
            p.fill(POISON);
        }
        exps.fill(u32::MAX);
        seq += 1;
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
}
