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
//!
//! `pptof calibrate noise --live` takes both sweeps through the running daemon instead
//! (`noise_live`, beside this file, which the command dispatches to) and hands the model
//! to it.

use crate::cli::CliError;
use crate::depth::photon_transfer::measure;
use crate::io::npy;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Through the running daemon instead of files: run a dark sweep (it asks you to cap
    /// the lens) and a flat sweep (lens open, a steady scene), measure the model and hand
    /// it to the daemon, which writes it to its `[sensor] file` and uses it from the next
    /// sweep on.
    #[arg(long)]
    pub(super) live: bool,
    /// With --live: frames in each of the two sweeps (one per delay, 10 ps apart; A + B
    /// does not depend on the delay).
    #[arg(long, default_value_t = 32, requires = "live")]
    pub(super) planes: usize,
    /// With --live: start each sweep without waiting for Enter (the lens already capped,
    /// then opened, by other means).
    #[arg(long, requires = "live")]
    pub(super) no_wait: bool,
    /// With --live: give up when a sweep has not arrived after this long, s.
    #[arg(long, default_value_t = 120.0, requires = "live")]
    pub(super) timeout: f64,
    /// Directory of a dark sweep (its intensity.npy).
    #[arg(long, required_unless_present = "live", conflicts_with = "live")]
    dark: Option<PathBuf>,
    /// Directory of a flat sweep (its intensity.npy), same size as the dark one.
    #[arg(long, required_unless_present = "live", conflicts_with = "live")]
    flat: Option<PathBuf>,
    /// Frames averaged into each plane of the sweeps.
    #[arg(long, default_value_t = 1, conflicts_with = "live")]
    frames: usize,
    /// A + B at or above this is saturated and left out, DN (hw-sim's sensor without its
    /// black level: 2 (4095 - 64)); with --live, the pixels the daemon flagged saturated
    /// are left out instead.
    #[arg(long, default_value_t = 8062.0, conflicts_with = "live")]
    saturation: f64,
    /// The taps are not rounded to whole DN (no 1/12 DN^2 of rounding per tap); with
    /// --live, the daemon's model says whether they are.
    #[arg(long, conflicts_with = "live")]
    unquantized: bool,
    /// The noise model's file (TOML); with --live the daemon writes its `[sensor] file`.
    #[arg(long, required_unless_present = "live", conflicts_with = "live")]
    out: Option<PathBuf>,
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

/// The model from two sweeps on file (`--dark`, `--flat`); `--live` is `noise_live`'s.
pub fn run(a: Args) -> Result<(), CliError> {
    let (dark_dir, flat_dir, out) = (
        a.dark.clone().expect("required by clap"),
        a.flat.clone().expect("required by clap"),
        a.out.clone().expect("required by clap"),
    );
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
    let (dark, _, pixels) = intensity(&dark_dir)?;
    let (flat, _, flat_pixels) = intensity(&flat_dir)?;
    if flat_pixels != pixels {
        return Err(CliError::Input(format!(
            "{} has {flat_pixels} pixels per plane, {} has {pixels}",
            flat_dir.display(),
            dark_dir.display()
        )));
    }
    let t = measure(&dark, &flat, pixels, a.frames, a.saturation, !a.unquantized)
        .map_err(|e| CliError::Input(e.to_string()))?;
    t.model
        .check()
        .map_err(|e| CliError::Failed(format!("the measured model is impossible: {e}")))?;
    let comment = format!(
        "pptof calibrate noise: photon transfer of {} (dark) and {} (flat), {} and {} pixels",
        dark_dir.display(),
        flat_dir.display(),
        t.pixels.0,
        t.pixels.1
    );
    // Written whole or not at all, so a daemon never reads half a model.
    let text = t.model.to_toml(&comment);
    crate::io::whole::write_whole(&out, |f| std::io::Write::write_all(f, text.as_bytes()))
        .map_err(|e| CliError::Failed(format!("cannot write {}: {e}", out.display())))?;
    let mut line = measured_json(&t);
    line.insert("out".into(), out.display().to_string().into());
    println!("{}", serde_json::Value::Object(line));
    Ok(())
}

/// The measured model and what it was measured from, as the JSON line gives them.
pub(super) fn measured_json(
    t: &crate::depth::photon_transfer::PhotonTransfer,
) -> serde_json::Map<String, serde_json::Value> {
    let serde_json::Value::Object(m) = serde_json::json!({
        "electrons_per_dn": t.model.electrons_per_dn,
        "read_noise_e": t.model.read_noise_e,
        "dark_offset_dn": t.model.dark_offset_dn,
        "dark_variance_dn2": t.dark_variance_dn2,
        "flat_intercept_dn2": t.intercept_dn2,
        "bins": t.bins.len(),
        "pixels": [t.pixels.0, t.pixels.1],
    }) else {
        unreachable!("a JSON object literal")
    };
    m
}
