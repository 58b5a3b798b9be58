//! `scheme = "target"` sweeps: planned when they start, from the last depth frame the
//! daemon made (its amplitudes, noise and bounds as measured, `depth::planner::measured`)
//! through the daemon's reference and bench geometry, into delays and frames per delay
//! that reach the sweep's precision over its depth range in the fewest raw frames.
//! Starting the sweep again plans again, from what the frames of the plan measured.
//!
//! **In bench seconds.** Unless the sweep fixes `exposure_us`, the exposure is planned too
//! (`depth::planner::exposure`): the plan is made at the last frame's exposure, at the
//! longest one the camera's rate allows and at the saturation limit of the brightest
//! planned pixel, and the one of fewest bench seconds runs. The frame's noise splits into
//! its shot and read parts through the sensor's noise model; on residual noise the plan
//! keeps the frame's exposure.

use super::sweeps::{Sweep, Target};
use crate::depth::planner::exposure::{choose, CameraTiming, TapRoom, Timed};
use crate::depth::planner::lobes::Rivals;
use crate::depth::planner::measured::{from_frame, Measured};
use crate::depth::planner::Limits;
use crate::device::delay::DEFAULT_MAX_PS;
use crate::stage::{DepthOutput, Stage};

/// What the camera allows a plan: its timing and a tap's full scale (DN).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanCamera {
    pub timing: CameraTiming,
    pub tap_full_scale_dn: f64,
}

fn timed_json(t: &Timed) -> serde_json::Value {
    serde_json::json!({
        "exposure_us": t.exposure_us,
        "frame_rate_hz": t.frame_rate_hz,
        "delays_ns": t.plan.delays.iter().map(|d| d.0 as f64 / 1e3).collect::<Vec<_>>(),
        "frames_per_delay": t.plan.frames_per_delay,
        "raw_frames": t.plan.raw_frames(),
        "bench_seconds": t.bench_seconds,
    })
}

/// `sweep` (a target sweep) planned from `last`, the exposure now `exposure_now_us` (the
/// status's, where the frame does not say its own) and the one a client set, `set_us`
/// (which the plan keeps): the sweep to run and the plan as JSON.
pub fn plan(
    stage: &Stage,
    camera: &PlanCamera,
    last: Option<&DepthOutput>,
    exposure_now_us: u32,
    set_us: Option<u32>,
    sweep: &Sweep,
    t: &Target,
) -> Result<(Sweep, serde_json::Value), String> {
    let placement = stage.placement().ok_or_else(|| {
        format!(
            "sweep `{}`: a target sweep needs the bench geometry ([scene] file) to turn paths into depth",
            sweep.name
        )
    })?;
    let last = last.ok_or_else(|| {
        format!(
            "sweep `{}`: no depth frame yet to plan from (frames are estimated while a client \
             subscribes to a depth output); run a sweep that sees {}-{} m with a client \
             subscribed, then start this one again",
            sweep.name, t.range_m.0, t.range_m.1
        )
    })?;
    let delays_s: Vec<f64> = last.delays_ps.iter().map(|&p| p as f64 * 1e-12).collect();
    let frames = (last.bench.used as usize / delays_s.len().max(1)).max(1);
    let m = Measured {
        delays_s: &delays_s,
        frames_per_delay: frames,
        path: &last.path,
        crlb: &last.crlb,
        validity: &last.validity,
        amplitude: &last.amplitude,
        noise: stage.noise.as_ref(),
    };
    let planning = from_frame(stage.reference(), placement, &m, t.range_m)
        .map_err(|e| format!("sweep `{}`: {e}", sweep.name))?;
    let limits = Limits {
        min_delays: crate::depth::planner::MIN_DELAYS,
        max_delays: t.max_delays,
        max_frames_per_delay: t.max_frames_per_delay,
        window_ps: planning.window_ps,
        min_spacing_ps: t.min_spacing_ps,
    };
    // The frame's exposure (as its board reported it), which its amplitudes were seen at.
    let frame_us = match last.bench.exposure_us {
        0 => exposure_now_us,
        us => us,
    };
    let (now_us, keep, why_kept) = match (set_us, t.exposure_us) {
        (Some(us), _) => (us, true, Some("a client set the exposure (set_exposure)")),
        (None, Some(us)) => (us, true, Some("the sweep's exposure_us")),
        (None, None) if !planning.rescales() => (
            frame_us,
            true,
            Some("residual noise does not split into shot and read noise"),
        ),
        (None, None) => (frame_us, false, None),
    };
    let saturation_us = match stage.noise.as_ref() {
        Some(n) => TapRoom::of(n, camera.tap_full_scale_dn)
            .exposure_us(planning.brightest_tap_dn, frame_us as f64),
        None => f64::NAN,
    };
    let reference = stage.reference();
    // The stage's distant-hypothesis test, which the plan's pixels must pass.
    let rivals = stage
        .setup
        .ambiguity_false_alarm
        .zip(stage.surface_delays())
        .map(|(rate, range_s)| Rivals {
            range_s,
            false_alarm: rate,
            keep_share: t.keep_share,
            window_ps: (0, DEFAULT_MAX_PS),
        });
    let choice = choose(now_us, keep, saturation_us, &camera.timing, |us| {
        planning
            .at_exposure(us as f64 / frame_us as f64)
            .problem(reference)
            .with_rivals(rivals)
            .plan(t.target_m, t.quantile, &limits)
    })
    .map_err(|e| format!("sweep `{}`: {e}", sweep.name))?;
    let plan = choice.best.plan.clone();
    let mut info = serde_json::json!({
        "target_mm": t.target_m * 1e3,
        "quantile": t.quantile.name(),
        "confidence": t.quantile.confidence(),
        "range_m": [t.range_m.0, t.range_m.1],
        "delays_ns": plan.delays.iter().map(|d| d.0 as f64 / 1e3).collect::<Vec<_>>(),
        "frames_per_delay": plan.frames_per_delay,
        "raw_frames": plan.raw_frames(),
        "predicted_median_m": plan.predicted.median_m,
        "predicted_p99_m": plan.predicted.p99_m,
        "predicted_max_m": plan.predicted.max_m,
        "predicted_kept_share": plan.lobes.map(|l| l.kept_share),
        "closest_rival": plan.lobes.map(|l| l.closest_rival),
        "planned_from_frame": last.sequence,
        "pixels": planning.pixels,
        "exposure_us": choice.best.exposure_us,
        "frame_rate_hz": choice.best.frame_rate_hz,
        "bench_seconds": choice.best.bench_seconds,
        "frame_exposure_us": frame_us,
        "saturation_limit_us": saturation_us.is_finite().then_some(saturation_us.floor()),
        "at_exposure": choice.current.as_ref().ok().map(timed_json),
    });
    if let Some(why) = why_kept {
        info["exposure_kept"] = why.into();
    }
    Ok((
        Sweep {
            name: sweep.name.clone(),
            delays: plan.delays,
            frames_per_delay: plan.frames_per_delay,
            exposure_us: choice.best.exposure_us,
            repeat: sweep.repeat,
            target: Some(t.clone()),
            rolling: sweep.rolling,
        },
        info,
    ))
}
