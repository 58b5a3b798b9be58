//! `pptof calibrate`: the reference curve and the depth offset d_o from a sweep over a plane
//! at a known distance (paper section VI-E; docs/depth.md).
//!
//! Reads `DIR/sweep.npy` (A - B), `DIR/intensity.npy` (A + B less the black level) and
//! `DIR/delays.npy`; the scene file gives the camera, the emitter and the plane (its
//! objects), from which every pixel's geometric path |E - T| + |T - R| follows. Writes
//! `OUT/reference.npy` (float64 N x 2, peak at zero lag) and prints one line of JSON with
//! d_o and the pixels used. The sweep should be dark-room (no ambient light) and cover the
//! correlation peak.
//!
//! `pptof calibrate noise` measures the sensor's noise model instead (see [`noise`]).

use super::{ensure_dir, CliError};
use crate::depth::calibration::calibrate;
use crate::io::npy::{self, Dtype};
use hw_sim::primitives::first_hit;
use hw_sim::scene::SceneConfig;
use std::path::PathBuf;

mod noise;

#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct Args {
    #[command(subcommand)]
    what: Option<What>,
    /// Directory with sweep.npy, intensity.npy and delays.npy of a sweep over the plane.
    #[arg(long = "in", required = true)]
    input: Option<PathBuf>,
    /// Scene file describing the bench and the plane (its camera, emitter and objects).
    #[arg(long, required = true)]
    plane: Option<PathBuf>,
    /// Lag bin width, ps.
    #[arg(long, default_value_t = 20.0)]
    bin_ps: f64,
    /// A + B range of usable samples, DN: darker or brighter (saturated) pixels are skipped.
    #[arg(long, num_args = 2, default_values_t = [100.0, 8062.0])]
    sum_range: Vec<f64>,
    /// Output directory for reference.npy.
    #[arg(long, required = true)]
    out: Option<PathBuf>,
}

/// What else `pptof calibrate` measures.
#[derive(Debug, clap::Subcommand)]
enum What {
    /// The sensor's noise model (conversion gain, read noise, dark offset) from a dark and
    /// a flat sweep by the photon-transfer method; writes the file `[sensor] file` and
    /// `pptof depth --noise-file` read.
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
        Some(What::Noise(n)) => noise::run(n),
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
    let sum = npy::read(&a.input.join("intensity.npy"))?;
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
    let scene = SceneConfig::load(&a.plane)?;
    if (scene.camera.width, scene.camera.height) != (w, h) {
        return Err(input(format!(
            "{}: the camera is {}x{} but the sweep is {w}x{h}",
            a.plane.display(),
            scene.camera.width,
            scene.camera.height
        )));
    }
    let cam = scene.camera();
    let objects = scene.primitives();
    let e = scene.emitter.position_m;
    let paths: Vec<f64> = (0..h)
        .flat_map(|row| (0..w).map(move |col| (row, col)))
        .map(|(row, col)| {
            let ray = cam.ray(col, row);
            first_hit(&objects, &ray).map_or(f64::NAN, |hit| (e - ray.at(hit.t)).norm() + hit.t)
        })
        .collect();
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
    npy::write_f64(&a.out.join("reference.npy"), &[rows.len() / 2, 2], &rows)?;
    println!(
        "{{\"depth_offset_m\": {:.6}, \"pixels_used\": {}, \"reference_rows\": {}}}",
        cal.depth_offset_m,
        cal.pixels_used,
        rows.len() / 2
    );
    Ok(())
}
