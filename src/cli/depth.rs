//! `pptof depth`: depth from a recorded or simulated sweep, the contract other tools use.
//!
//! Reads `DIR/sweep.npy` (float32 or float64, M x H x W), `DIR/delays.npy` (float64 M,
//! seconds) and `DIR/reference.npy` (float64 N x 2: lag in seconds, value), and if present
//! `DIR/intensity.npy` (A + B less the black level, M x H x W) to flag saturated pixels and
//! to give each pixel its noise from the sensor model (`--noise`). Writes into `--out`:
//! `path.npy` (float32 H x W, metres, NaN where invalid; float32 like `grab`'s),
//! `validity.npy` (uint8 codes, docs/depth.md), `amplitude.npy` (float32), `crlb.npy`
//! (float32, metres, NaN where unknown), and with `--geometry` `depth.npy` (float32 z,
//! metres, NaN where invalid), `depth.png` (16-bit millimetres, 0 = invalid), `cloud.ply`
//! (camera optical frame, or `--frame world`) and `camera_info.yaml`. One line of JSON on
//! stdout.

use super::ambiguity::{ambiguity_note, parse_pair, surface_paths, AmbiguityArg};
use super::cloud::FrameArg;
use super::multipath::{multipath_note, MultipathArg};
use super::saturation::{sum_mask, tap_mask, Adc};
use super::{ensure_dir, CliError};
use crate::depth::frame::{DepthFrame, Estimator, Samples, Scratch, Sigma};
use crate::depth::matched_filter::PaperPlan;
use crate::depth::ml::{MlParams, MlPlan};
use crate::depth::noise::{NoiseSource, SensorNoise};
use crate::depth::parametric::{fit, Model};
use crate::depth::reference::ReferenceCurve;
use crate::depth::{Offset, Validity};
use crate::device::delay::{DelayPs, DEFAULT_MAX_PS};
use crate::io::npy::{self, Dtype};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EstimatorName {
    Ml,
    Paper,
    Gaussian,
    Sines,
    Fourier,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OffsetArg {
    Free,
    Zero,
}

/// Where each pixel's noise level comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum NoiseArg {
    /// The sensor model from intensity.npy when it exists, else the residual.
    Auto,
    /// The sensor model from intensity.npy (required).
    Model,
    /// Each pixel's fit residual.
    Residual,
}

/// Whether mixed pixels are looked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MixedArg {
    /// The fit test, where the noise is known (model or --sigma).
    Fit,
    /// None.
    Off,
}

/// Whether pixels whose light changed during the sweep are looked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SteadyLightArg {
    /// The steady-light test at --mixed-false-alarm, with the sensor model.
    Test,
    /// None (room lamps that flicker between frames).
    Off,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Directory with sweep.npy, delays.npy, reference.npy (the layout `pptof simulate` writes).
    #[arg(long = "in")]
    input: PathBuf,
    #[arg(long, value_enum, default_value_t = EstimatorName::Ml)]
    estimator: EstimatorName,
    /// Whether the offset b of m = a C(s - tau) + b is estimated or known to be zero.
    #[arg(long, value_enum, default_value_t = OffsetArg::Free)]
    offset: OffsetArg,
    /// Scene file whose camera, emitter and depth offset place each path in 3-D.
    #[arg(long)]
    geometry: Option<PathBuf>,
    #[command(flatten)]
    frame: FrameArg,
    /// One noise standard deviation for every pixel's samples (their units), instead of
    /// `--noise`.
    #[arg(long)]
    sigma: Option<f64>,
    /// Each pixel's noise: the sensor model from its A + B (intensity.npy), or its fit's
    /// residual with M - 3 degrees of freedom (M - 2 with `--offset zero`).
    #[arg(long, value_enum, default_value_t = NoiseArg::Auto)]
    noise: NoiseArg,
    /// The sensor model's parameters from a file `pptof calibrate noise` wrote, instead of
    /// the --gain/--read-noise/--dark-offset options.
    #[arg(long)]
    noise_file: Option<PathBuf>,
    /// Frames averaged per delay in sweep.npy (`pptof simulate --frames-per-delay`, the
    /// daemon's `frames_per_delay`): the sensor model's variance is 1/K of one frame's.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    frames_per_delay: u32,
    /// Conversion gain of the sensor model, electrons per DN (hw-sim's sensor: 1).
    #[arg(long, default_value_t = 1.0)]
    gain_e_per_dn: f64,
    /// Read noise of one tap, electrons RMS (hw-sim's sensor: 5).
    #[arg(long, default_value_t = 5.0)]
    read_noise_e: f64,
    /// What intensity.npy reads without light, DN [default: the black level the folder's
    /// black_level.toml states (`pptof record --npy` writes it), else 0: `pptof simulate`
    /// writes A + B less the black level].
    #[arg(long)]
    dark_offset_dn: Option<f64>,
    /// Detection's false-alarm rate per pixel (docs/depth.md): of the light test with the
    /// sensor model, of the correlation test without it.
    #[arg(long, default_value_t = 1e-6)]
    false_alarm: f64,
    /// With the sensor model, the rate at which a pixel that has light but none of the
    /// lamp's modulation (ambient light only) passes the correlation test [default:
    /// --false-alarm].
    #[arg(long)]
    modulation_false_alarm: Option<f64>,
    /// The fit test for mixed pixels (flying pixels at depth edges), with the noise known:
    /// a residual beyond the chi^2 quantile of 1 - --mixed-false-alarm is code 8.
    #[arg(long, value_enum, default_value_t = MixedArg::Fit)]
    mixed: MixedArg,
    /// The rate at which the fit test flags a pixel with a single echo (and the
    /// steady-light test one whose light held).
    #[arg(long, default_value_t = 1e-4)]
    mixed_false_alarm: f64,
    /// The steady-light test (docs/depth.md, "Light that changed during the sweep"): with
    /// the sensor model, a valid pixel whose A + B changed across the sweep beyond its
    /// noise is code 8.
    #[arg(long, value_enum, default_value_t = SteadyLightArg::Test)]
    steady_light: SteadyLightArg,
    /// The distant-hypothesis test (docs/depth.md, "Surfaces beyond the window"): a valid
    /// delay must fit clearly better than every delay of another lobe the scene can
    /// produce; else code 10 ("ambiguous"), or 2 where that delay fits better and lies
    /// beyond the window.
    #[arg(long, value_enum, default_value_t = AmbiguityArg::Test)]
    ambiguity: AmbiguityArg,
    /// The multipath bound (docs/depth.md, "Multipath"): later, weaker returns inside the
    /// main lobe (a floor or wall bounce) bias the one-echo path; `bound` reports the
    /// direct return with a bound that covers them, at a price on every pixel.
    #[arg(long, value_enum, default_value_t = MultipathArg::Off)]
    multipath: MultipathArg,
    /// The rate at which a pixel's returns spread beyond what the multipath bound allows.
    #[arg(long, default_value_t = 1e-3)]
    multipath_rate: f64,
    /// The rate at which a surface at another lobe's delay passes the distant-hypothesis
    /// test as valid.
    #[arg(long, default_value_t = 1e-6)]
    ambiguity_false_alarm: f64,
    /// The z-depths of the nearest and farthest surfaces the camera can see, metres
    /// (`NEAR,FAR`; needs --geometry): the distant-hypothesis test considers only the
    /// paths they can produce [default: from the camera itself to beyond every lag the
    /// reference covers].
    #[arg(long, value_parser = parse_pair, value_name = "NEAR,FAR")]
    surfaces_m: Option<(f64, f64)>,
    /// Compare with the truth_*.npy files `pptof simulate` wrote beside the sweep: the
    /// confidence figures in the JSON line.
    #[arg(long)]
    truth: bool,
    /// A + B (less the black levels) at or above this flags a pixel saturated, instead of
    /// a tap at the ADC's full scale as `DIR/adc.toml` gives it (`pptof simulate` writes
    /// it from the scene's `adc_bits`; without one, the board's 12 bits above a black
    /// level of 64 DN).
    #[arg(long)]
    saturation: Option<f64>,
    /// Worker threads [default: the machine's cores].
    #[arg(long)]
    threads: Option<usize>,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

/// The sweep's delays (s) as the delayer could have held them: finite, within its
/// 0-50 ns, on its 10 ps grid, and each distinct (a repeated delay is a second frame, not
/// a second sample of the correlation).
pub(super) fn check_delays(delays: &[f64]) -> Result<(), String> {
    let mut seen = std::collections::BTreeMap::new();
    for (i, &d) in delays.iter().enumerate() {
        if !d.is_finite() {
            return Err(format!("delay {i} ({d}) is not finite"));
        }
        let ps = DelayPs::from_seconds(d, DEFAULT_MAX_PS).map_err(|e| format!("delay {i}: {e}"))?;
        if let Some(j) = seen.insert(ps, i) {
            return Err(format!(
                "delays {j} and {i} are both {} ns; allowed: distinct delays",
                ps.seconds() * 1e9
            ));
        }
    }
    Ok(())
}

fn input(msg: String) -> CliError {
    CliError::Input(msg)
}

fn read(dir: &Path, name: &str) -> Result<npy::Array, CliError> {
    Ok(npy::read(&dir.join(name))?)
}

/// Length: the command's steps in the order they run (read and check the inputs, build the
/// estimator, estimate, apply the light tests, write the files, print the JSON line), each
/// a few lines over the same dozen locals; split up, they would travel as arguments.
pub fn run(a: Args) -> Result<(), CliError> {
    // Three steps: reading and checking the files, estimating, writing the outputs.
    let mut progress = crate::study::progress::Progress::new("depth", 3);
    let sweep = read(&a.input, "sweep.npy")?;
    let delays = read(&a.input, "delays.npy")?;
    let reference = read(&a.input, "reference.npy")?;
    let name = |f: &str| a.input.join(f).display().to_string();
    let [m, h, w] = sweep.shape[..] else {
        return Err(input(format!(
            "{}: shape {:?}; expected M x H x W",
            name("sweep.npy"),
            sweep.shape
        )));
    };
    if !matches!(sweep.dtype, Dtype::F32 | Dtype::F64) {
        return Err(input(format!(
            "{}: dtype {}; expected float32 or float64",
            name("sweep.npy"),
            sweep.dtype.name()
        )));
    }
    if delays.dtype != Dtype::F64 || delays.shape.len() != 1 {
        return Err(input(format!(
            "{}: {} of shape {:?}; expected float64 of shape (M,)",
            name("delays.npy"),
            delays.dtype.name(),
            delays.shape
        )));
    }
    if delays.shape[0] == 0 {
        return Err(input(format!(
            "{}: the delay set is empty",
            name("delays.npy")
        )));
    }
    if delays.shape[0] != m {
        return Err(input(format!(
            "{} has {} delays but sweep.npy has {m} frames",
            name("delays.npy"),
            delays.shape[0]
        )));
    }
    check_delays(&delays.data).map_err(|e| input(format!("{}: {e}", name("delays.npy"))))?;
    if reference.dtype != Dtype::F64 || reference.shape.len() != 2 || reference.shape[1] != 2 {
        return Err(input(format!(
            "{}: {} of shape {:?}; expected float64 of shape (N, 2): lag in seconds, value",
            name("reference.npy"),
            reference.dtype.name(),
            reference.shape
        )));
    }
    let curve = ReferenceCurve::from_rows(&reference.data)
        .map_err(|e| input(format!("{}: {e}", name("reference.npy"))))?;
    let offset = match a.offset {
        OffsetArg::Free => Offset::Free,
        OffsetArg::Zero => Offset::Zero,
    };
    if let Some(s) = a.sigma {
        if !(s.is_finite() && s > 0.0) {
            return Err(input(format!(
                "--sigma {s}: allowed: a positive noise level"
            )));
        }
    }
    if !(a.false_alarm > 0.0 && a.false_alarm < 1.0) {
        return Err(input(format!(
            "--false-alarm {}: allowed: above 0 and below 1 (per pixel, e.g. 1e-6)",
            a.false_alarm
        )));
    }
    let intensity = read_intensity(&a.input, &sweep.shape)?;
    let adc = Adc::beside(&a.input)?;
    let saturated = intensity.as_ref().map(|i| match a.saturation {
        Some(level) => sum_mask(i, level),
        None => tap_mask(&sweep.data, i, &adc.unwrap_or(Adc::BOARD)),
    });
    let (sigma_map, source) = noise(&a, intensity.as_ref(), w * h)?;
    let modulation = a.modulation_false_alarm.unwrap_or(a.false_alarm);
    if !(modulation > 0.0 && modulation < 1.0) {
        return Err(input(format!(
            "--modulation-false-alarm {modulation}: allowed: above 0 and below 1"
        )));
    }
    let correlation_rate = match source {
        NoiseSource::Model => modulation,
        _ => a.false_alarm,
    };
    if !(a.mixed_false_alarm > 0.0 && a.mixed_false_alarm < 1.0) {
        return Err(input(format!(
            "--mixed-false-alarm {}: allowed: above 0 and below 1",
            a.mixed_false_alarm
        )));
    }
    let fit = (a.mixed == MixedArg::Fit).then_some(a.mixed_false_alarm);
    if !(a.ambiguity_false_alarm > 0.0 && a.ambiguity_false_alarm < 1.0) {
        return Err(input(format!(
            "--ambiguity-false-alarm {}: allowed: above 0 and below 1",
            a.ambiguity_false_alarm
        )));
    }
    if !(a.multipath_rate > 0.0 && a.multipath_rate < 0.5) {
        return Err(input(format!(
            "--multipath-rate {}: allowed: above 0 and below 0.5",
            a.multipath_rate
        )));
    }
    let multipath = (a.multipath == MultipathArg::Bound).then_some(a.multipath_rate);
    let distant = match a.ambiguity {
        AmbiguityArg::Test => Some((
            a.ambiguity_false_alarm,
            surface_paths(a.geometry.as_deref(), a.surfaces_m, w, h)?,
        )),
        AmbiguityArg::Off => None,
    };
    let estimator = build(
        a.estimator,
        &curve,
        &delays.data,
        offset,
        (correlation_rate, fit),
        distant,
        multipath,
    )?;
    let ambiguity = ambiguity_note(&estimator, distant.map(|(rate, _)| rate));
    let sigma = match (a.sigma, &sigma_map) {
        (Some(s), _) => Sigma::Constant(s),
        (None, Some(map)) => Sigma::PerPixel(map),
        (None, None) => Sigma::Residual,
    };
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |t| t.get()))
        .max(1);
    let mut scratch: Vec<Scratch> = (0..threads).map(|_| Scratch::new(&estimator)).collect();
    let mut frame = DepthFrame::new(w, h);
    // The reader widened float32 exactly; narrowed back, such a sweep takes the kernel
    // that reads single-precision planes in place (on AVX-512 machines sixteen pixels at
    // a time), which gives the double-precision kernel's results bit for bit.
    let narrowed: Vec<f32>;
    let view = if sweep.dtype == Dtype::F32 {
        narrowed = sweep.data.iter().map(|&v| v as f32).collect();
        Samples::F32(&narrowed)
    } else {
        Samples::F64(&sweep.data)
    };
    progress.tick();
    let start = Instant::now();
    estimator.estimate_frame(view, saturated.as_deref(), sigma, &mut scratch, &mut frame);
    if let Some(map) = &sigma_map {
        crate::depth::frame::mark_no_light(map, &mut frame.validity);
        // The steady-light test, at the fit test's rate.
        let steady = (a.steady_light == SteadyLightArg::Test).then_some(a.mixed_false_alarm);
        if let (Some(p), Some(sum)) = (steady, intensity.as_ref()) {
            let planes = sum.data.len() / (w * h).max(1);
            let cut = crate::depth::steady_light::cut(planes, p);
            crate::depth::steady_light::mark(&sum.data, w * h, 0, map, &mut frame.validity, cut);
        }
    }
    crate::depth::frame::clear_invalid(&frame.validity, &mut frame.path_m, &mut frame.crlb_m);
    let multipath_note = multipath_note(&estimator, a.multipath_rate);
    let seconds = start.elapsed().as_secs_f64();
    progress.tick();
    ensure_dir(&a.out)?;
    let out = |f: &str| a.out.join(f);
    let depth = match &a.geometry {
        Some(scene) => Some(super::cloud::place(
            scene,
            &mut frame,
            &a.out,
            a.frame.frame,
        )?),
        None => None,
    };
    let narrow = |v: &[f64]| -> Vec<f32> { v.iter().map(|&x| x as f32).collect() };
    npy::write_f32(&out("path.npy"), &[h, w], &narrow(&frame.path_m))?;
    npy::write_u8(&out("validity.npy"), &[h, w], &frame.validity)?;
    npy::write_f32(&out("amplitude.npy"), &[h, w], &narrow(&frame.amplitude))?;
    npy::write_f32(&out("crlb.npy"), &[h, w], &narrow(&frame.crlb_m))?;
    let counts = serde_json::Value::Object(Validity::counts(&frame.validity));
    let saturation = super::saturation::note(a.saturation, adc, &frame.validity);
    let truth = match a.truth {
        true => format!(
            ", \"truth\": {}",
            compare(&a.input, &frame, depth.as_deref())?
        ),
        false => String::new(),
    };
    progress.tick();
    drop(progress);
    println!(
        "{{\"pixels\": {}, \"valid_fraction\": {:.6}, \"estimator_seconds\": {seconds:.6}, \"estimator\": \"{:?}\", \"delays\": {m}, \"threads\": {threads}, \"noise\": \"{}\", \"validity\": {counts}, \"saturation\": {saturation}, \"ambiguity\": {ambiguity}{multipath_note}{truth}}}",
        w * h,
        frame.valid_fraction(),
        a.estimator,
        source.name(),
    );
    Ok(())
}

/// Each pixel's sigma as `--noise` and `--sigma` ask, and where it came from.
fn noise(
    a: &Args,
    intensity: Option<&npy::Array>,
    pixels: usize,
) -> Result<(Option<Vec<f64>>, NoiseSource), CliError> {
    if a.sigma.is_some() {
        return Ok((None, NoiseSource::Given));
    }
    let intensity = match (a.noise, intensity) {
        (NoiseArg::Residual, _) | (NoiseArg::Auto, None) => {
            return Ok((None, NoiseSource::Residual))
        }
        (NoiseArg::Model, None) => {
            return Err(input(format!(
                "--noise model: {} is missing; the sensor model needs each pixel's A + B",
                a.input.join("intensity.npy").display()
            )))
        }
        (_, Some(i)) => i,
    };
    let model = match &a.noise_file {
        Some(p) => SensorNoise::load(p).map_err(input)?,
        None => {
            let m = SensorNoise {
                electrons_per_dn: a.gain_e_per_dn,
                read_noise_e: a.read_noise_e,
                dark_offset_dn: match a.dark_offset_dn {
                    Some(d) => d,
                    None => super::record_npy::black_level(&a.input)?,
                },
                quantized: true,
            };
            m.check().map_err(|e| {
                let flag = match e.key {
                    "electrons_per_dn" => "--gain-e-per-dn",
                    "read_noise_e" => "--read-noise-e",
                    _ => "--dark-offset-dn",
                };
                input(format!("{flag} {}: allowed: {}", e.value, e.allowed))
            })?;
            m
        }
    };
    let mut sigma = vec![0.0; pixels];
    model.light_map(
        &intensity.data,
        a.frames_per_delay as usize,
        a.false_alarm,
        &mut sigma,
    );
    Ok((Some(sigma), NoiseSource::Model))
}

/// The confidence figures against the truth files `pptof simulate` wrote into `dir`.
fn compare(dir: &Path, frame: &DepthFrame, depth: Option<&[f64]>) -> Result<String, CliError> {
    let n = frame.width * frame.height;
    let shape = [frame.height, frame.width];
    let load = |f: &str| -> Result<Vec<f64>, CliError> {
        let arr = read(dir, f)?;
        if arr.shape != shape {
            return Err(input(format!(
                "{}: shape {:?}; expected {shape:?} as the sweep",
                dir.join(f).display(),
                arr.shape
            )));
        }
        Ok(arr.data)
    };
    let path = load("truth_path.npy")?;
    let z = load("truth_depth.npy")?;
    let flag = |v: Vec<f64>| -> Vec<bool> { v.iter().map(|&x| x != 0.0).collect() };
    let hit = flag(load("truth_hit.npy")?);
    let lit = flag(load("truth_lit.npy")?);
    let mixed = match dir.join("truth_mixed.npy").exists() {
        true => Some(flag(load("truth_mixed.npy")?)),
        false => None,
    };
    let mut acc = crate::depth::accuracy::Accuracy::default();
    acc.add(
        crate::depth::accuracy::Outputs {
            validity: &frame.validity,
            path_m: &frame.path_m,
            crlb_m: &frame.crlb_m,
            depth_m: depth,
        },
        crate::depth::accuracy::Truth {
            path_m: &path,
            depth_m: &z,
            hit: &hit,
            lit: &lit,
            mixed: mixed.as_deref(),
        },
    );
    debug_assert_eq!(acc.pixels, n);
    Ok(acc.to_json().to_string())
}

/// The estimator named on the command line for this reference and delay set.
fn build(
    name: EstimatorName,
    curve: &ReferenceCurve,
    delays: &[f64],
    offset: Offset,
    (false_alarm, fit_false_alarm): (f64, Option<f64>),
    distant: Option<(f64, Option<(f64, f64)>)>,
    multipath_rate: Option<f64>,
) -> Result<Estimator, CliError> {
    let c = pptof_base::units::SPEED_OF_LIGHT;
    let params = MlParams {
        offset,
        false_alarm,
        fit_false_alarm,
        distant_false_alarm: distant.map(|(rate, _)| rate),
        distant_range_s: distant.and_then(|(_, r)| r.map(|(lo, hi)| (lo / c, hi / c))),
        gain_margin: crate::depth::ml::GAIN_MARGIN,
        multipath_rate,
        ..MlParams::default()
    };
    let plan_err =
        |e: crate::depth::ml::PlanError| input(format!("reference.npy / delays.npy: {e}"));
    Ok(match name {
        EstimatorName::Ml => Estimator::Ml(MlPlan::new(curve, delays, &params).map_err(plan_err)?),
        EstimatorName::Paper => {
            Estimator::Paper(PaperPlan::new(curve, delays, offset).map_err(plan_err)?)
        }
        EstimatorName::Gaussian | EstimatorName::Sines | EstimatorName::Fourier => {
            let model = match name {
                EstimatorName::Gaussian => Model::Gaussian,
                EstimatorName::Sines => Model::Sines,
                _ => Model::Fourier,
            };
            // Fit over the lags the delay set can meet: the peak +- (span + half a lobe).
            let smin = delays.iter().copied().fold(f64::INFINITY, f64::min);
            let smax = delays.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let reach = (smax - smin) + 0.5 * curve.main_lobe_width();
            let (lo, hi) = curve.domain();
            let (flo, fhi) = (
                (curve.peak_lag() - reach).max(lo),
                (curve.peak_lag() + reach).min(hi),
            );
            let f = fit(model, curve, flo, fhi).ok_or_else(|| {
                input(format!(
                    "reference.npy: too few samples in {flo:e}..{fhi:e} s to fit the {} model",
                    model.name()
                ))
            })?;
            eprintln!(
                "pptof: {} fit over {:.3}..{:.3} ns: R^2 = {:.6}{}",
                model.name(),
                flo * 1e9,
                fhi * 1e9,
                f.r_squared,
                if f.converged { "" } else { " (not converged)" }
            );
            let model_curve = f
                .reference(4096)
                .map_err(|e| input(format!("the fitted {} model: {e}", model.name())))?;
            Estimator::Ml(MlPlan::new(&model_curve, delays, &params).map_err(plan_err)?)
        }
    })
}

/// `intensity.npy` (A + B, M x H x W like the sweep) if it exists.
fn read_intensity(dir: &Path, shape: &[usize]) -> Result<Option<npy::Array>, CliError> {
    let path = dir.join("intensity.npy");
    if !path.exists() {
        return Ok(None);
    }
    let a = npy::read(&path)?;
    if a.shape != shape {
        return Err(input(format!(
            "{}: shape {:?} differs from sweep.npy's {shape:?}",
            path.display(),
            a.shape
        )));
    }
    Ok(Some(a))
}
