//! The sweep planner on the simulated Boehler bench (scene economy): the plan that brings
//! the worst |z error| of the star (0.24-0.28 m) to 20 mm in the fewest raw frames, from the
//! bench's own gain and noise (the scene's sensor, `study::population`), against uniform,
//! random and sparse-ruler sets of M = 4, 8 and 16 delays over the same window at the same
//! raw frames, each by its predicted and its measured error (a simulated sweep of its
//! delays with its frames averaged, estimated as the daemon does).

use super::common::estimate_simulated;
use super::output::{line_plot, num, Csv, OutputError, Scale, Series};
use super::population::{scene_planning, world_noise};
use super::progress::Progress;
use super::Size;
use crate::depth::delay_set::{delay_set, Scheme};
use crate::depth::placement::Placement;
use crate::depth::planner::{Limits, Quantile, DEFAULT_CONFIDENCE};
use crate::depth::reference::ReferenceCurve;
use crate::depth::Validity;
use crate::device::delay::DelayPs;
use hw_sim::scene::SceneConfig;
use hw_sim::world::{Noise, World};
use std::path::Path;

/// Columns of `plan.csv`.
pub const COLUMNS: [&str; 10] = [
    "set",
    "m",
    "frames_per_delay",
    "raw_frames",
    "delays_ns",
    "predicted_p99_m",
    "predicted_max_m",
    "measured_p99_m",
    "measured_worst_m",
    "meets_target",
];

const LIFIMAX: &str = include_str!("../../config/scenes/lifimax-25cm.toml");

/// The depth range planned for, m, and the target (worst |z error|), m.
const RANGE: (f64, f64) = (0.24, 0.28);
const TARGET: f64 = 0.020;

fn err(out: &Path, detail: impl ToString) -> OutputError {
    OutputError {
        path: out.into(),
        detail: detail.to_string(),
    }
}

/// The p99 and the largest |z error| of the valid pixels whose true depth is in the range,
/// from a sweep of `delays` with `frames` frames averaged per delay.
fn measure(
    world: &World,
    reference: &ReferenceCurve,
    placement: &Placement,
    delays: &[DelayPs],
    frames: usize,
    seed: u64,
) -> (f64, f64) {
    let ds: Vec<f64> = delays.iter().map(|d| d.seconds()).collect();
    let sweep = world.sweep_averaged(&ds, Noise::Sensor, seed, frames);
    let (w, h) = (world.pixels.width, world.pixels.height);
    let frame = estimate_simulated(world, reference, &ds, &sweep, frames);
    let p = &world.pixels;
    let mut e = Vec::new();
    for i in 0..w * h {
        let t = p.truth_depth_m[i];
        if frame.validity[i] == Validity::Valid as u8 && (RANGE.0..=RANGE.1).contains(&t) {
            if let Some(z) = placement.depth_of_path(i, frame.path_m[i]) {
                e.push((z - t).abs());
            }
        }
    }
    if e.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    e.sort_by(f64::total_cmp);
    (e[(e.len() - 1) * 99 / 100], e[e.len() - 1])
}

/// A set of `m` delays of `scheme` over the window `lo..=hi` ps.
fn set_of(scheme: &str, m: usize, (lo, hi): (u32, u32), seed: u64) -> Option<Vec<DelayPs>> {
    let scheme = match scheme {
        "uniform" => Scheme::Uniform,
        "random" => Scheme::Random { seed },
        _ => Scheme::SparseRuler,
    };
    let (start, width) = (lo as f64 * 1e-12, (hi - lo) as f64 * 1e-12);
    delay_set(&scheme, m, start, width, 50e-9).ok()
}

pub fn run(out: &Path, size: Size, seed: u64) -> Result<String, OutputError> {
    let text = match size {
        Size::Tiny => LIFIMAX
            .replace("width = 640", "width = 64")
            .replace("height = 240", "height = 24")
            .replace(
                "pixel_pitch_m = [10e-6, 10e-6]",
                "pixel_pitch_m = [100e-6, 100e-6]",
            ),
        _ => LIFIMAX.to_string(),
    };
    let cfg = SceneConfig::parse(&text, Path::new("lifimax-25cm.toml")).map_err(|e| err(out, e))?;
    let world = World::new(cfg.clone()).map_err(|e| err(out, e))?;
    let noise = world_noise(&world);
    let planning = scene_planning(&world, RANGE, &noise).map_err(|e| err(out, e))?;
    let problem = planning.problem();
    let placement = Placement::from_scene(&cfg, None);
    let limits = Limits {
        min_delays: crate::depth::planner::MIN_DELAYS,
        max_delays: if size == Size::Tiny { 6 } else { 16 },
        max_frames_per_delay: 1000,
        window_ps: planning.window_ps,
        min_spacing_ps: 200,
    };
    let plan = problem
        .plan(TARGET, Quantile::MAX, &limits)
        .map_err(|e| err(out, e))?;
    let raw = plan.raw_frames();
    let mut sets: Vec<(String, Vec<DelayPs>, usize)> =
        vec![("planned".into(), plan.delays.clone(), plan.frames_per_delay)];
    for scheme in ["uniform", "random", "sparse-ruler"] {
        for m in [4usize, 8, 16] {
            if m > raw {
                continue;
            }
            if let Some(d) = set_of(scheme, m, planning.window_ps, seed) {
                sets.push((scheme.into(), d, raw / m));
            }
        }
    }
    let mut csv = Csv::new(&COLUMNS);
    let mut progress = Progress::new("plan", sets.len());
    let mut measured_series: Vec<Series> = Vec::new();
    for (name, delays, k) in &sets {
        let predicted = problem.predict(delays, *k, DEFAULT_CONFIDENCE);
        let (p99, worst) = measure(&world, &planning.reference, &placement, delays, *k, seed);
        let ns: Vec<String> = delays
            .iter()
            .map(|d| format!("{:.2}", d.seconds() * 1e9))
            .collect();
        csv.push(vec![
            name.clone(),
            delays.len().to_string(),
            k.to_string(),
            (delays.len() * k).to_string(),
            ns.join(" "),
            num(predicted.p99_m),
            num(predicted.max_m),
            num(p99),
            num(worst),
            (worst <= TARGET).to_string(),
        ]);
        let point = (delays.len() as f64, worst * 1e3);
        match measured_series.iter_mut().find(|s| s.label == *name) {
            Some(s) => s.points.push(point),
            None => measured_series.push(Series {
                label: name.clone(),
                points: vec![point],
                bound: false,
            }),
        }
        progress.tick();
    }
    measured_series.push(Series {
        label: format!("target {} mm", TARGET * 1e3),
        points: vec![(4.0, TARGET * 1e3), (16.0, TARGET * 1e3)],
        bound: true,
    });
    line_plot(
        &out.join("plan.png"),
        &format!("measured worst |z error| at {raw} raw frames (LiFiMAX bench, 0.24-0.28 m)"),
        ("delays M", "worst |z error| (mm)"),
        &measured_series,
        Scale::Linear,
    )?;
    csv.write(&out.join("plan.csv"))?;
    let planned = problem.predict(&plan.delays, plan.frames_per_delay, DEFAULT_CONFIDENCE);
    Ok(format!(
        "# plan: the sweep planner\n\nThe simulated LiFiMAX Boehler bench (its sensor's gain and noise), \
         z-depth 0.24-0.28 m, target {} mm worst |z error|. The plan: {} delays x {} frames = {raw} raw \
         frames ({:.1} s at 5 fps), predicted worst {:.1} mm. `plan.csv` measures it and uniform, random and \
         sparse-ruler sets of M = 4, 8, 16 over the same window at the same raw frames, each by its \
         predicted and measured p99 and worst error.\n\n- ![plan.png](plan.png)\n",
        TARGET * 1e3,
        plan.delays.len(),
        plan.frames_per_delay,
        raw as f64 / 5.0,
        planned.max_m * 1e3,
    ))
}
