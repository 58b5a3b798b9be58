//! `pptof calibrate`: the reference curve and the depth offset d_o from a sweep over a plane
//! at a known distance (paper section VI-E; docs/depth.md).
//!
//! Reads `DIR/sweep.npy` (A - B), `DIR/intensity.npy` (A + B less the black level, or
//! with the black level `DIR/black_level.toml` states, as `pptof record --npy` writes it)
//! and `DIR/delays.npy`; the scene file gives the camera, the emitter and the plane (its
//! objects), from which every pixel's geometric path |E - T| + |T - R| follows. Writes
//! `OUT/reference.npy` (float64 N x 2, peak at zero lag) and prints one line of JSON with
//! d_o and the pixels used. The sweep should be dark-room (no ambient light) and cover the
//! correlation peak.
//!
//! `pptof calibrate --live --plane SCENE.toml` does the same through the daemon (see
//! [`live`]): it runs the calibration sweep, calibrates from it and hands the curve and d_o
//! to the daemon, which writes them where its config says and estimates with them from
//! the next sweep on, without a restart.
//!
//! `pptof calibrate noise` measures the sensor's noise model instead (see [`noise`]), from
//! files or through the daemon (`--live`, see [`noise_live`]).

use super::{ensure_dir, CliError};
use crate::depth::calibration::calibrate;
use crate::io::npy::{self, Dtype};
use hw_sim::primitives::first_hit;
use hw_sim::scene::SceneConfig;
use std::path::PathBuf;

mod live;
mod noise;
mod noise_live;

#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct Args {
    #[command(subcommand)]
    what: Option<What>,
    /// Directory with sweep.npy, intensity.npy and delays.npy of a sweep over the plane.
    #[arg(long = "in", required_unless_present = "live", conflicts_with = "live")]
    input: Option<PathBuf>,
    /// Through the running daemon instead of files: run its calibration sweep over the
    /// plane, calibrate, and hand the curve and d_o to the daemon (which writes them to its
    /// `[calibration] reference` and uses them from the next sweep on).
    #[arg(long)]
    live: bool,
    /// With --live: the delays, START,WIDTH,COUNT in ns (uniform, on the delayer's 10 ps
    /// grid), run as sweeps of at most 40 delays so each fits the daemon's memory budget
    /// with a raw subscriber.
    #[arg(long, default_value = "0,50,201", requires = "live")]
    delays_ns: String,
    /// With --live: raw frames averaged at each delay.
    #[arg(long, default_value_t = 4, requires = "live")]
    frames_per_delay: usize,
    /// With --live: a sweep of the daemon's to run whole instead of --delays-ns.
    #[arg(long, requires = "live", conflicts_with = "delays_ns")]
    sweep: Option<String>,
    /// With --live: give up when the sweep has not arrived after this long, s.
    #[arg(long, default_value_t = 300.0, requires = "live")]
    timeout: f64,
    #[command(flatten)]
    socket: super::live::SocketArg,
    /// Scene file describing the bench and the plane (its camera, emitter and objects).
    #[arg(long, required = true)]
    plane: Option<PathBuf>,
    /// Lag bin width, ps.
    #[arg(long, default_value_t = 20.0)]
    bin_ps: f64,
    /// A + B range of usable samples, DN: darker or brighter (saturated) pixels are skipped.
    #[arg(long, num_args = 2, default_values_t = [100.0, 8062.0])]
    sum_range: Vec<f64>,
    /// Output directory for reference.npy (and reference.toml, its d_o).
    #[arg(long, required_unless_present = "live", conflicts_with = "live")]
    out: Option<PathBuf>,
}

/// What else `pptof calibrate` measures.
#[derive(Debug, clap::Subcommand)]
enum What {
    /// The sensor's noise model (conversion gain, read noise, dark offset) from a dark and
    /// a flat sweep by the photon-transfer method; writes the file `[sensor] file` and
    /// `pptof depth --noise-file` read.
    #[command(
        after_help = "Example:\n  pptof calibrate noise --live   (through the daemon: it asks for the lens cap; docs/calibrate.md)\n  pptof calibrate noise --dark dark/0000 --flat flat/0000 --out noise.toml"
    )]
    Noise(noise::Args),
}

/// The reference calibration's arguments, once clap has checked them.
struct Reference {
    input: PathBuf,
    plane: PathBuf,
    bin_ps: f64,
    sum_range: Vec<f64>,
    out: PathBuf,
}

pub fn run(a: Args) -> Result<(), CliError> {
    match a.what {
        Some(What::Noise(n)) if n.live => noise_live::run(&n, a.socket),
        Some(What::Noise(n)) => noise::run(n),
        None if a.live => live::run(live::Live {
            plane: a.plane.expect("required by clap"),
            bin_ps: a.bin_ps,
            sum_range: (a.sum_range[0], a.sum_range[1]),
            delays_ns: a.delays_ns,
            frames_per_delay: a.frames_per_delay,
            sweep: a.sweep,
            timeout: a.timeout,
            socket: a.socket,
        }),
        None => reference(Reference {
            input: a.input.expect("required by clap"),
            plane: a.plane.expect("required by clap"),
            bin_ps: a.bin_ps,
            sum_range: a.sum_range,
            out: a.out.expect("required by clap"),
        }),
    }
}

fn reference(a: Reference) -> Result<(), CliError> {
    let input = |m: String| CliError::Input(m);
    if !(a.bin_ps.is_finite() && a.bin_ps > 0.0) {
        return Err(input(format!(
            "--bin-ps {}: allowed: a positive width",
            a.bin_ps
        )));
    }
    let sweep = npy::read(&a.input.join("sweep.npy"))?;
    let mut sum = npy::read(&a.input.join("intensity.npy"))?;
    // A sweep `pptof record --npy` wrote keeps the black level and says what it is.
    let black = super::record_npy::black_level(&a.input)?;
    if black != 0.0 {
        sum.data.iter_mut().for_each(|v| *v -= black);
    }
    let delays = npy::read(&a.input.join("delays.npy"))?;
    let [m, h, w] = sweep.shape[..] else {
        return Err(input(format!(
            "{}: shape {:?}; expected M x H x W",
            a.input.join("sweep.npy").display(),
            sweep.shape
        )));
    };
    if sum.shape != sweep.shape {
        return Err(input(format!(
            "{}: shape {:?} differs from sweep.npy's {:?}",
            a.input.join("intensity.npy").display(),
            sum.shape,
            sweep.shape
        )));
    }
    if delays.dtype != Dtype::F64 || delays.shape != [m] {
        return Err(input(format!(
            "{}: expected float64 of shape ({m},)",
            a.input.join("delays.npy").display()
        )));
    }
    super::depth::check_delays(&delays.data)
        .map_err(|e| input(format!("{}: {e}", a.input.join("delays.npy").display())))?;
    let scene = load_plane(&a.plane, (w, h))?;
    let paths = plane_paths(&scene);
    let cal = calibrate(
        &sweep.data,
        &sum.data,
        &delays.data,
        &paths,
        a.bin_ps * 1e-12,
        (a.sum_range[0], a.sum_range[1]),
    )
    .map_err(|e| input(format!("{}: {e}", a.input.display())))?;
    ensure_dir(&a.out)?;
    let rows: Vec<f64> = cal
        .reference
        .lags()
        .iter()
        .zip(cal.reference.values())
        .flat_map(|(&x, &y)| [x, y])
        .collect();
    let pairs: Vec<[f64; 2]> = rows.chunks_exact(2).map(|r| [r[0], r[1]]).collect();
    crate::daemon::calibration::write(&a.out.join("reference.npy"), &pairs, cal.depth_offset_m)
        .map_err(CliError::Failed)?;
    println!(
        "{{\"depth_offset_m\": {:.6}, \"pixels_used\": {}, \"reference_rows\": {}}}",
        cal.depth_offset_m,
        cal.pixels_used,
        rows.len() / 2
    );
    Ok(())
}

/// The plane's scene file, its camera checked against the sweep's `w` x `h`.
fn load_plane(path: &std::path::Path, size: (usize, usize)) -> Result<SceneConfig, CliError> {
    let scene = SceneConfig::load(path)?;
    check_plane(&scene, path, size)?;
    Ok(scene)
}

/// The plane's camera (`path` names it) is the sweep's `w` x `h`.
fn check_plane(
    scene: &SceneConfig,
    path: &std::path::Path,
    (w, h): (usize, usize),
) -> Result<(), CliError> {
    if (scene.camera.width, scene.camera.height) != (w, h) {
        return Err(CliError::Input(format!(
            "{}: the camera is {}x{} but the sweep is {w}x{h}",
            path.display(),
            scene.camera.width,
            scene.camera.height
        )));
    }
    Ok(())
}

/// Every pixel's geometric path over the plane, |E - T| + |T - R| (m, d_o excluded; NaN
/// where its ray meets nothing).
fn plane_paths(scene: &SceneConfig) -> Vec<f64> {
    let cam = scene.camera();
    let objects = scene.primitives();
    let e = scene.emitter.position_m;
    let (w, h) = (scene.camera.width, scene.camera.height);
    (0..h)
        .flat_map(|row| (0..w).map(move |col| (row, col)))
        .map(|(row, col)| {
            let ray = cam.ray(col, row);
            first_hit(&objects, &ray).map_or(f64::NAN, |hit| (e - ray.at(hit.t)).norm() + hit.t)
        })
        .collect()
}
