//! `scheme = "target"` sweeps: planned when they start, from the last depth frame the
//! daemon made (its amplitudes, noise and bounds as measured, `depth::planner::measured`)
//! through the daemon's reference and bench geometry, into delays and frames per delay
//! that reach the sweep's precision over its depth range in the fewest raw frames.
//! Starting the sweep again plans again, from what the frames of the plan measured.

use super::sweeps::{Sweep, Target};
use crate::depth::planner::measured::{from_frame, Measured};
use crate::depth::planner::Limits;
use crate::stage::{DepthOutput, Stage};

/// `sweep` (a target sweep) planned from `last`: the sweep to run and the plan as JSON.
pub fn plan(
    stage: &Stage,
    last: Option<&DepthOutput>,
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
    };
    let planning = from_frame(stage.reference(), placement, &m, t.range_m)
        .map_err(|e| format!("sweep `{}`: {e}", sweep.name))?;
    let limits = Limits {
        max_delays: t.max_delays,
        max_frames_per_delay: t.max_frames_per_delay,
        window_ps: planning.window_ps,
        min_spacing_ps: t.min_spacing_ps,
    };
    let plan = planning
        .problem(stage.reference())
        .plan(t.target_m, t.quantile, &limits)
        .map_err(|e| format!("sweep `{}`: {e}", sweep.name))?;
    let info = serde_json::json!({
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
        "planned_from_frame": last.sequence,
        "pixels": planning.pixels,
    });
    Ok((
        Sweep {
            name: sweep.name.clone(),
            delays: plan.delays,
            frames_per_delay: plan.frames_per_delay,
            exposure_us: sweep.exposure_us,
            repeat: sweep.repeat,
            target: Some(t.clone()),
            rolling: sweep.rolling,
        },
        info,
    ))
}
