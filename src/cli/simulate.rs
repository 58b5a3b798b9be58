//! `pptof simulate`: a delay sweep of a scene, written as NPY files.
//!
//! Writes into `--out`: `sweep.npy` (float32 M x H x W, A - B in DN), `intensity.npy`
//! (float32 M x H x W, A + B in DN less the black level), `delays.npy` (float64 M, seconds),
//! `reference.npy` (float64 N x 2, lag in seconds and C), `truth_path.npy` (float64 H x W,
//! metres, total path including d_o), `truth_depth.npy` (float64 H x W, metres, z in the
//! camera frame), `truth_hit.npy` (uint8 H x W, 1 where the ray hits an object; the two
//! truth arrays hold 0 elsewhere) and `truth_lit.npy` (uint8 H x W, 1 where the lamp's
//! light reaches what the pixel sees: signal electrons above 0), and with `[camera]
//! subpixels` above 1 `truth_mixed.npy` (uint8 H x W, 1 where the pixel's footprint holds
//! paths more than 1 mm apart), and `adc.toml` (the camera's ADC depth and black level, by
//! which `pptof depth` judges saturation). The truth path and depth are the pixel centre's
//! ray's.

use super::{ensure_dir, load_scene, CliError};
use crate::device::delay::{DelayPs, DEFAULT_MAX_PS};
use crate::io::npy;
use hw_sim::world::{Noise, World};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scene file [default: the built-in Boehler-star bench, config/scenes/boehler-25cm.toml].
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Reference delays, comma-separated, in ns (or with a unit: 12.5ns, 12500ps), on the
    /// delayer's 10 ps grid within 0..50 ns. Default: the paper's M = 4 uniform samples.
    #[arg(long, default_value = "0,12.5,25,37.5", allow_hyphen_values = true)]
    delays_ns: String,
    /// AWGN at this measurement SNR instead of the scene's sensor noise, dB:
    /// SNR = mean over the M samples of s^2 / sigma^2, per pixel.
    #[arg(long, allow_hyphen_values = true)]
    snr_db: Option<f64>,
    /// Frames averaged per delay, each with its own sensor noise (as the daemon's
    /// `frames_per_delay`); `--snr-db` noise is added once to the mean.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    frames_per_delay: u32,
    /// Seed of the noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory (created if needed).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: Args) -> Result<(), CliError> {
    let delays = DelayPs::parse_list(&a.delays_ns, DEFAULT_MAX_PS)
        .map_err(|e| CliError::Input(format!("--delays-ns: {e}")))?;
    let noise = match a.snr_db {
        Some(x) if x.is_finite() && (-100.0..=300.0).contains(&x) => Noise::AwgnSnrDb(x),
        Some(x) => {
            return Err(CliError::Input(format!(
                "--snr-db {x}: allowed: -100 to 300 dB"
            )))
        }
        None => Noise::Sensor,
    };
    let scene = load_scene(a.scene.as_ref())?;
    let start = Instant::now();
    eprintln!("pptof: building the world ...");
    let world = World::new(scene)?;
    if world.moving() {
        eprintln!(
            "pptof: note: the scene's objects move (velocity_m_per_s), but a simulated sweep \
             has no clock: every frame and the truth show them where the file puts them \
             (the daemon's simulated benches render the motion)"
        );
    }
    let (w, h) = (world.pixels.width, world.pixels.height);
    eprintln!(
        "pptof: simulating {} delays on {w}x{h} pixels ...",
        delays.len()
    );
    let delays_s: Vec<f64> = delays.iter().map(|d| d.seconds()).collect();
    let mut progress = crate::study::progress::Progress::new("simulate", delays.len());
    let frames = a.frames_per_delay as usize;
    let sweep = world.sweep_averaged_with(&delays_s, noise, a.seed, frames, |_| progress.tick());
    drop(progress);
    let m = delays.len();
    ensure_dir(&a.out)?;
    let out = |name: &str| a.out.join(name);
    npy::write_f32(&out("sweep.npy"), &[m, h, w], &sweep.diff)?;
    npy::write_f32(&out("intensity.npy"), &[m, h, w], &sweep.sum)?;
    npy::write_f64(&out("delays.npy"), &[m], &delays_s)?;
    // The camera's ADC, so `pptof depth` flags saturation at this camera's full scale.
    let adc = super::saturation::Adc {
        adc_bits: (world.sensor.full_scale_dn + 1.0).log2().round() as u32,
        black_level_dn: match noise {
            Noise::Sensor => world.sensor.black_level_dn,
            _ => 0.0,
        },
    };
    std::fs::write(out(super::saturation::ADC_FILE), adc.to_toml()).map_err(|e| {
        CliError::Failed(format!(
            "{}: {e}",
            out(super::saturation::ADC_FILE).display()
        ))
    })?;
    let grid = super::reference::lag_grid(world.source.default_window(), None)?;
    let rows = crate::depth::reference::correlation_rows(
        &world.correlation.table(grid.0, grid.1, grid.2).values,
        grid,
    );
    npy::write_f64(&out("reference.npy"), &[grid.2, 2], &rows)?;
    npy::write_f64(&out("truth_path.npy"), &[h, w], &world.pixels.truth_path_m)?;
    npy::write_f64(
        &out("truth_depth.npy"),
        &[h, w],
        &world.pixels.truth_depth_m,
    )?;
    let hit: Vec<u8> = world.pixels.hit.iter().map(|&b| b as u8).collect();
    npy::write_u8(&out("truth_hit.npy"), &[h, w], &hit)?;
    let lit: Vec<u8> = world
        .pixels
        .signal_e
        .iter()
        .map(|&e| (e > 0.0) as u8)
        .collect();
    npy::write_u8(&out("truth_lit.npy"), &[h, w], &lit)?;
    if !world.pixels.mixed.is_empty() {
        let mixed: Vec<u8> = world.pixels.mixed.iter().map(|&m| m as u8).collect();
        npy::write_u8(&out("truth_mixed.npy"), &[h, w], &mixed)?;
    }
    println!(
        "{{\"pixels\": {}, \"delays\": {m}, \"frames_per_delay\": {}, \"noise\": \"{}\", \"seconds\": {:.3}, \"out\": \"{}\"}}",
        w * h,
        a.frames_per_delay,
        match noise {
            Noise::AwgnSnrDb(x) => format!("awgn {x} dB"),
            _ => "sensor".into(),
        },
        start.elapsed().as_secs_f64(),
        a.out.display().to_string().replace('\\', "\\\\").replace('"', "\\\"")
    );
    Ok(())
}
