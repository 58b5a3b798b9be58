//! `pptof plan`: the delays and frames per delay that reach a depth precision over a range
//! of interest in the fewest raw frames, written as a sweep file the daemon loads as it is.
//!
//! Prints one line of JSON: the plan (delays_ns, frames_per_delay, raw_frames,
//! bench_seconds at the frame rate, the predicted median, p99 and max |z error|), a
//! uniform set of equal cost over the same window for comparison, and the fewest raw
//! frames a uniform set needs for the same target.
//!
//! **Bench seconds, not raw frames.** The exposure is a variable too (unless
//! `--keep-exposure`): a longer one collects more light per frame, so fewer frames reach
//! the target, while the frame period is at least the exposure plus the readout
//! (`--readout-us`) and at least one over the camera's rate (`--frame-rate-hz`). The plan
//! is made at the given exposure, at the longest one the period allows, and at the longest
//! one before the brightest planned pixel's tap comes within 5 sigma of full scale; the one
//! of fewest bench seconds wins, and the JSON line gives it (`exposure_us`,
//! `frame_rate_hz`, `bench_seconds`) beside the plan at the given exposure (`at_exposure`).

use super::ambiguity::{parse_pair, AmbiguityArg};
use super::{load_scene, CliError};
use crate::daemon::sweeps;
use crate::depth::noise::SensorNoise;
use crate::depth::placement::Placement;
use crate::depth::planner::exposure::{choose, CameraTiming, TapRoom, Timed};
use crate::depth::planner::lobes::{Rivals, DEFAULT_KEEP_SHARE};
use crate::depth::planner::{
    Limits, Plan, PlanError, Prediction, Problem, Quantile, DEFAULT_CONFIDENCE, MIN_DELAYS,
};
use crate::device::delay::{DelayPs, DEFAULT_MAX_PS};
use crate::io::whole::write_whole;
use crate::study::population::{scene_planning, world_noise};
use std::io::Write;
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum QuantileArg {
    Max,
    P99,
    Median,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scene file [default: the built-in Boehler-star bench].
    #[arg(long)]
    scene: Option<PathBuf>,
    /// The z-depth range of interest, NEAR,FAR in metres: the plan holds for surfaces
    /// anywhere in it.
    #[arg(long, allow_hyphen_values = true)]
    range_m: String,
    /// The precision to reach, mm of |z error|.
    #[arg(long)]
    target_mm: f64,
    /// Which statistic of the scene's |z error| the target bounds: the largest over the
    /// pixels, the 99th percentile or the median.
    #[arg(long, value_enum, default_value_t = QuantileArg::Max)]
    quantile: QuantileArg,
    /// With `--quantile max`: the share of frames whose worst pixel meets the target
    /// (0.5 plans the median frame's worst error).
    #[arg(long, default_value_t = DEFAULT_CONFIDENCE)]
    confidence: f64,
    /// Fewest delays in the sweep (the plan of fewest raw frames with at least this many).
    #[arg(long, default_value_t = MIN_DELAYS)]
    min_delays: usize,
    /// Most delays in the sweep.
    #[arg(long, default_value_t = 16)]
    max_delays: usize,
    /// Whether the plan's pixels must pass the estimator's distant-hypothesis test
    /// (docs/depth.md, "Surfaces beyond the window"), as `pptof depth` and the daemon run
    /// it unless told `off`: with `test` the delays also tell the target from every other
    /// lobe the scene's surfaces can produce.
    #[arg(long, value_enum, default_value_t = AmbiguityArg::Test)]
    ambiguity: AmbiguityArg,
    /// The test's false-alarm rate, as the estimator will run it.
    #[arg(long, default_value_t = 1e-6)]
    ambiguity_false_alarm: f64,
    /// The z-depths of the nearest and farthest surfaces the camera can see, metres
    /// (`NEAR,FAR`), as the estimator will be told them [default: from the camera itself
    /// to beyond every lag the reference covers].
    #[arg(long, value_parser = parse_pair, value_name = "NEAR,FAR")]
    surfaces_m: Option<(f64, f64)>,
    /// The share of the planned pixels the distant-hypothesis test should keep
    /// (predicted; the JSON line's `predicted_kept_share`).
    #[arg(long, default_value_t = DEFAULT_KEEP_SHARE)]
    keep_share: f64,
    /// Most frames averaged per delay.
    #[arg(long, default_value_t = 1000)]
    max_frames_per_delay: usize,
    /// Least distance between two delays, ns (two delays closer than this are one
    /// measurement twice, not two).
    #[arg(long, default_value_t = 0.2)]
    min_spacing_ns: f64,
    /// The camera's frame rate, Hz: bench seconds are raw frames over it.
    #[arg(long, default_value_t = 5.0)]
    frame_rate_hz: f64,
    /// The sensor model from a file `pptof calibrate noise` wrote [default: the scene's
    /// sensor].
    #[arg(long)]
    noise_file: Option<PathBuf>,
    /// Write the plan as a sweep file here (one `[[sweep]]`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// The planned sweep's name.
    #[arg(long, default_value = "planned")]
    name: String,
    /// The exposure now, µs: the plan is also made at it (and only at it with
    /// --keep-exposure) [default: the scene's].
    #[arg(long)]
    exposure_us: Option<u32>,
    /// Plan at --exposure-us only, in the fewest raw frames.
    #[arg(long)]
    keep_exposure: bool,
    /// The camera's readout after each exposure, µs: the frame period is at least the
    /// exposure plus this.
    #[arg(long, default_value_t = 0)]
    readout_us: u32,
}

fn input(msg: impl Into<String>) -> CliError {
    CliError::Input(msg.into())
}

/// `NEAR,FAR` in metres.
pub(super) fn parse_range(text: &str) -> Result<(f64, f64), String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("--range-m {text}: allowed: NEAR,FAR in metres, e.g. 0.24,0.28"))?;
    match v[..] {
        [near, far] if near.is_finite() && far.is_finite() && 0.0 < near && near < far => {
            Ok((near, far))
        }
        _ => Err(format!(
            "--range-m {text}: allowed: NEAR,FAR in metres with 0 < NEAR < FAR"
        )),
    }
}

fn ns(delays: &[DelayPs]) -> String {
    let v: Vec<String> = delays
        .iter()
        .map(|d| format!("{}", d.0 as f64 / 1e3))
        .collect();
    format!("[{}]", v.join(", "))
}

fn prediction_json(p: &Prediction) -> String {
    format!(
        "\"predicted_median_m\": {:.6}, \"predicted_p99_m\": {:.6}, \"predicted_max_m\": {:.6}",
        p.median_m, p.p99_m, p.max_m
    )
}

/// What the plan predicts of the distant-hypothesis test: the share of its pixels kept and
/// the closest rival lobe's correlation (null without the test).
fn lobes_json(plan: &Plan) -> String {
    match plan.lobes {
        Some(l) => format!(
            "\"predicted_kept_share\": {:.4}, \"closest_rival\": {:.5}",
            l.kept_share, l.closest_rival
        ),
        None => "\"predicted_kept_share\": null, \"closest_rival\": null".into(),
    }
}

/// A plan at one exposure as JSON: its exposure, rate, delays, frames and bench time.
fn timed_json(t: &Timed) -> String {
    format!(
        "{{\"exposure_us\": {}, \"frame_rate_hz\": {:.3}, \"delays_ns\": {}, \"frames_per_delay\": {}, \"raw_frames\": {}, \"bench_seconds\": {:.3}}}",
        t.exposure_us,
        t.frame_rate_hz,
        ns(&t.plan.delays),
        t.plan.frames_per_delay,
        t.plan.raw_frames(),
        t.bench_seconds
    )
}

/// The fewest raw frames of a uniform set over `window` that meets the target, and its M.
fn cheapest_uniform(
    problem: &Problem,
    window: (u32, u32),
    target: f64,
    q: Quantile,
    limits: &Limits,
) -> Option<(usize, usize)> {
    let qf = problem.population.quantile_factor(q);
    (MIN_DELAYS..=limits.max_delays.max(MIN_DELAYS))
        .filter_map(|m| {
            let ds: Vec<f64> = Problem::uniform(m, window)
                .iter()
                .map(|d| d.seconds())
                .collect();
            problem
                .frames_for(
                    problem.worst_bound(&ds),
                    qf,
                    target,
                    limits.max_frames_per_delay,
                )
                .map(|k| (m * k, m))
        })
        .min()
}

/// The sweep file of `plan`, with a comment saying what it was planned for.
fn sweep_file(a: &Args, best: &Timed, q: Quantile, scene: &str) -> String {
    let plan = &best.plan;
    format!(
        "# Planned by `pptof plan`: scene {scene}, z-depth {range} m, target {t} mm ({q}{c}).\n\
         # Predicted |z error|: median {med:.2} mm, p99 {p99:.2} mm, max {max:.2} mm;\n\
         # {raw} raw frames, {secs:.2} s at {fps:.1} fps.\n\
         [[sweep]]\n\
         name = {name}\n\
         scheme = \"explicit\"\n\
         delays_ns = {delays}\n\
         frames_per_delay = {k}\n\
         exposure_us = {exp}\n\
         repeat = 0\n",
        range = a.range_m,
        t = a.target_mm,
        q = q.name(),
        c = q.confidence().map_or(String::new(), |c| format!(
            " in {:.0} % of frames",
            c * 100.0
        )),
        med = plan.predicted.median_m * 1e3,
        p99 = plan.predicted.p99_m * 1e3,
        max = plan.predicted.max_m * 1e3,
        raw = plan.raw_frames(),
        secs = best.bench_seconds,
        fps = best.frame_rate_hz,
        name = toml::Value::String(a.name.clone()),
        delays = ns(&plan.delays),
        k = plan.frames_per_delay,
        exp = best.exposure_us,
    )
}

/// Length: the command's steps in order (inputs, the search, the exposure, the outputs),
/// over the same locals.
pub fn run(a: Args) -> Result<(), CliError> {
    let range = parse_range(&a.range_m).map_err(input)?;
    if !(a.target_mm.is_finite() && a.target_mm > 0.0) {
        return Err(input(format!(
            "--target-mm {}: allowed: a positive precision in mm",
            a.target_mm
        )));
    }
    if !(a.frame_rate_hz.is_finite() && a.frame_rate_hz > 0.0 && a.frame_rate_hz <= 1e4) {
        return Err(input(format!(
            "--frame-rate-hz {}: allowed: above 0, at most 10000",
            a.frame_rate_hz
        )));
    }
    if !(a.min_spacing_ns.is_finite() && (0.0..=50.0).contains(&a.min_spacing_ns)) {
        return Err(input(format!(
            "--min-spacing-ns {}: allowed: 0 to 50 ns",
            a.min_spacing_ns
        )));
    }
    if !(MIN_DELAYS..=256).contains(&a.max_delays) {
        return Err(input(format!(
            "--max-delays {}: allowed: {MIN_DELAYS} to 256",
            a.max_delays
        )));
    }
    if !(MIN_DELAYS..=a.max_delays).contains(&a.min_delays) {
        return Err(input(format!(
            "--min-delays {}: allowed: {MIN_DELAYS} to --max-delays ({})",
            a.min_delays, a.max_delays
        )));
    }
    if !(a.ambiguity_false_alarm > 0.0 && a.ambiguity_false_alarm < 0.5) {
        return Err(input(format!(
            "--ambiguity-false-alarm {}: allowed: a rate above 0 and below 0.5",
            a.ambiguity_false_alarm
        )));
    }
    if !(a.keep_share > 0.0 && a.keep_share < 1.0) {
        return Err(input(format!(
            "--keep-share {}: allowed: a share of pixels above 0 and below 1, e.g. 0.95",
            a.keep_share
        )));
    }
    if !(1..=100_000).contains(&a.max_frames_per_delay) {
        return Err(input(format!(
            "--max-frames-per-delay {}: allowed: 1 to 100000",
            a.max_frames_per_delay
        )));
    }
    if !Quantile::valid_confidence(a.confidence) {
        return Err(input(format!(
            "--confidence {}: allowed: a share of frames above 0 and below 1, e.g. 0.9",
            a.confidence
        )));
    }
    if a.quantile != QuantileArg::Max && a.confidence != DEFAULT_CONFIDENCE {
        return Err(input(format!(
            "--confidence {} is for --quantile max: p99 and median are statistics of each frame",
            a.confidence
        )));
    }
    let q = match a.quantile {
        QuantileArg::Max => Quantile::Max {
            confidence: a.confidence,
        },
        QuantileArg::P99 => Quantile::P99,
        QuantileArg::Median => Quantile::Median,
    };
    let scene = load_scene(a.scene.as_ref())?;
    let scene_name = a
        .scene
        .as_ref()
        .map_or("the built-in Boehler bench".into(), |p| {
            p.display().to_string()
        });
    eprintln!("pptof: building the world ...");
    let world = hw_sim::world::World::new(scene)?;
    let noise = match &a.noise_file {
        Some(p) => SensorNoise::load(p).map_err(input)?,
        None => world_noise(&world),
    };
    eprintln!(
        "pptof: the scene's pixels in {}..{} m ...",
        range.0, range.1
    );
    let planning = scene_planning(&world, range, &noise).map_err(input)?;
    let rivals = (a.ambiguity == AmbiguityArg::Test).then(|| {
        let p = Placement::from_scene(&world.scene, None);
        let (near, far) = a.surfaces_m.unwrap_or((0.0, f64::INFINITY));
        let (lo, hi) = p.path_bounds(near, far);
        let c = pptof_base::units::SPEED_OF_LIGHT;
        Rivals {
            range_s: (lo / c, hi / c),
            false_alarm: a.ambiguity_false_alarm,
            keep_share: a.keep_share,
            window_ps: (0, DEFAULT_MAX_PS),
        }
    });
    let limits = Limits {
        min_delays: a.min_delays,
        max_delays: a.max_delays,
        max_frames_per_delay: a.max_frames_per_delay,
        window_ps: planning.window_ps,
        min_spacing_ps: (a.min_spacing_ns * 1e3).round() as u32,
    };
    eprintln!(
        "pptof: planning for {} pixels, delays in {:.2}-{:.2} ns ...",
        planning.pixels,
        limits.window_ps.0 as f64 / 1e3,
        limits.window_ps.1 as f64 / 1e3
    );
    let target = a.target_mm * 1e-3;
    let scene_us = world.sensor.exposure_s * 1e6;
    let camera = CameraTiming {
        frame_rate_hz: a.frame_rate_hz,
        readout_us: a.readout_us,
        exposure_limits_us: (1, 50_000),
    };
    let s = &world.sensor;
    let room = TapRoom {
        room_dn: s.full_scale_dn - s.black_level_dn,
        electrons_per_dn: s.electrons_per_dn,
        read_noise_e: s.read_noise_e,
        quantized: true,
    };
    let saturation = room.exposure_us(planning.brightest_tap_dn, scene_us);
    if !a.keep_exposure {
        eprintln!(
            "pptof: planning at the saturation limit {saturation:.0} us and the frame period's {:.0} us too ...",
            camera.knee_us()
        );
    }
    let now_us = a.exposure_us.unwrap_or(scene_us.round().max(1.0) as u32);
    let choice = choose(now_us, a.keep_exposure, saturation, &camera, |e| {
        planning
            .at_exposure(e as f64 / scene_us)
            .problem()
            .with_rivals(rivals)
            .plan(target, q, &limits)
    })
    .map_err(|e| match e {
        PlanError::Input(m) => input(m),
        e => CliError::Failed(e.to_string()),
    })?;
    let best = &choice.best;
    let plan = best.plan.clone();
    let chosen = planning.at_exposure(best.exposure_us as f64 / scene_us);
    let problem = chosen.problem().with_rivals(rivals);
    let uniform = Problem::uniform(plan.delays.len(), limits.window_ps);
    let uniform_predicted = problem.predict(&uniform, plan.frames_per_delay, a.confidence);
    let cheapest = cheapest_uniform(&problem, limits.window_ps, target, q, &limits);
    if let Some(out) = &a.out {
        let text = sweep_file(&a, best, q, &scene_name);
        // What the daemon will load: checked before it is written.
        sweeps::parse(&text, out, DEFAULT_MAX_PS).map_err(|e| CliError::Failed(e.to_string()))?;
        write_whole(out, |f| f.write_all(text.as_bytes()))
            .map_err(|e| CliError::Failed(format!("cannot write {}: {e}", out.display())))?;
    }
    println!(
        "{{\"quantile\": \"{}\", \"confidence\": {}, \"target_m\": {target}, \"pixels\": {}, \"window_ns\": [{}, {}], \
         \"delays_ns\": {}, \"frames_per_delay\": {}, \"raw_frames\": {}, \"bench_seconds\": {:.3}, \
         \"exposure_us\": {}, \"frame_rate_hz\": {:.3}, {}, {}, \
         \"at_exposure\": {}, \
         \"uniform\": {{\"delays_ns\": {}, \"frames_per_delay\": {}, \"raw_frames\": {}, {}}}, \
         \"uniform_raw_frames_for_target\": {}}}",
        q.name(),
        q.confidence().map_or("null".into(), |c| c.to_string()),
        planning.pixels,
        limits.window_ps.0 as f64 / 1e3,
        limits.window_ps.1 as f64 / 1e3,
        ns(&plan.delays),
        plan.frames_per_delay,
        plan.raw_frames(),
        best.bench_seconds,
        best.exposure_us,
        best.frame_rate_hz,
        prediction_json(&plan.predicted),
        lobes_json(&plan),
        choice.current.as_ref().map_or("null".into(), timed_json),
        ns(&uniform),
        plan.frames_per_delay,
        plan.raw_frames(),
        prediction_json(&uniform_predicted),
        cheapest.map_or("null".into(), |c| c.0.to_string()),
    );
    Ok(())
}
