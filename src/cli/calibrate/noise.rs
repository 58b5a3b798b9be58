//! `pptof calibrate noise`: the sensor's noise model by the photon-transfer method.
//!
//! Reads `intensity.npy` (A + B, M x H x W) of a dark sweep (no light reaches the sensor:
//! the lamp off and the lens capped) and of a flat sweep (any steady scene with a spread
//! of brightness below saturation), fits the temporal variance of A + B against its mean
//! (`crate::depth::photon_transfer`) and writes the model as TOML (`--out`), the file the
//! daemon's `[sensor] file` and `pptof depth --noise-file` read. One line of JSON on stdout.
//!
//! The dark offset is measured in the files' own units: `pptof simulate` writes A + B with
//! the black level removed, so its sweeps give about 0 (the daemon's raw A + B keeps the
//! black level: a real board's sweeps give its 2 x black level).

use crate::cli::CliError;
use crate::depth::photon_transfer::measure;
use crate::io::npy;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Directory of a dark sweep (its intensity.npy).
    #[arg(long)]
    dark: PathBuf,
    /// Directory of a flat sweep (its intensity.npy), same size as the dark one.
    #[arg(long)]
    flat: PathBuf,
    /// Frames averaged into each plane of the sweeps.
    #[arg(long, default_value_t = 1)]
    frames: usize,
    /// A + B at or above this is saturated and left out, DN (hw-sim's sensor without its
    /// black level: 2 (4095 - 64)).
    #[arg(long, default_value_t = 8062.0)]
    saturation: f64,
    /// The taps are not rounded to whole DN (no 1/12 DN^2 of rounding per tap).
    #[arg(long)]
    unquantized: bool,
    /// The noise model's file (TOML).
    #[arg(long)]
    out: PathBuf,
}

/// intensity.npy of `dir`, as (values, M, pixels).
fn intensity(dir: &Path) -> Result<(Vec<f64>, usize, usize), CliError> {
    let path = dir.join("intensity.npy");
    let a = npy::read(&path)?;
    let [m, h, w] = a.shape[..] else {
        return Err(CliError::Input(format!(
            "{}: shape {:?}; expected M x H x W",
            path.display(),
            a.shape
        )));
    };
    Ok((a.data, m, h * w))
}

pub fn run(a: Args) -> Result<(), CliError> {
    if a.frames == 0 || a.frames > 1_000_000 {
        return Err(CliError::Input(format!(
            "--frames {}: allowed: 1 to 1000000",
            a.frames
        )));
    }
    if !(a.saturation.is_finite() && a.saturation > 0.0) {
        return Err(CliError::Input(format!(
            "--saturation {}: allowed: a positive level in DN",
            a.saturation
        )));
    }
    let (dark, _, pixels) = intensity(&a.dark)?;
    let (flat, _, flat_pixels) = intensity(&a.flat)?;
    if flat_pixels != pixels {
        return Err(CliError::Input(format!(
            "{} has {flat_pixels} pixels per plane, {} has {pixels}",
            a.flat.display(),
            a.dark.display()
        )));
    }
    let t = measure(&dark, &flat, pixels, a.frames, a.saturation, !a.unquantized)
        .map_err(|e| CliError::Input(e.to_string()))?;
    t.model
        .check()
        .map_err(|e| CliError::Failed(format!("the measured model is impossible: {e}")))?;
    let comment = format!(
        "pptof calibrate noise: photon transfer of {} (dark) and {} (flat), {} and {} pixels",
        a.dark.display(),
        a.flat.display(),
        t.pixels.0,
        t.pixels.1
    );
    // Written whole or not at all, so a daemon never reads half a model.
    let text = t.model.to_toml(&comment);
    crate::io::whole::write_whole(&a.out, |f| std::io::Write::write_all(f, text.as_bytes()))
        .map_err(|e| CliError::Failed(format!("cannot write {}: {e}", a.out.display())))?;
    println!(
        "{}",
        serde_json::json!({
            "electrons_per_dn": t.model.electrons_per_dn,
            "read_noise_e": t.model.read_noise_e,
            "dark_offset_dn": t.model.dark_offset_dn,
            "dark_variance_dn2": t.dark_variance_dn2,
            "flat_intercept_dn2": t.intercept_dn2,
            "bins": t.bins.len(),
            "pixels": [t.pixels.0, t.pixels.1],
            "out": a.out.display().to_string(),
        })
    );
    Ok(())
}
