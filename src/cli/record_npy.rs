//! `pptof record --npy DIR`: raw sweeps from the daemon as the NPY files the offline tools
//! read (`pptof depth --in`, `pptof calibrate --in`, `pptof calibrate noise`), one folder
//! per sweep (`DIR/0000`, `DIR/0001`, ...):
//!
//! - `sweep.npy`: float32 M x H x W, A - B per delay (DN, averaged over the frames at it);
//! - `intensity.npy`: float32 M x H x W, A + B as the daemon measured it, black level
//!   included (what `pptof calibrate noise` measures the dark offset from);
//! - `delays.npy`: float64 M, the acknowledged delays, seconds;
//! - `saturated.npy`: uint8 H x W, 1 where a tap reached full scale in any frame;
//! - `reference.npy`: the daemon's reference curve, float64 N x 2 (absent while it is
//!   uncalibrated), so `pptof depth --in` estimates as the daemon would;
//! - `black_level.toml`: `dark_offset_dn`, the black level of A + B in the daemon's noise
//!   model (absent without one), which `pptof calibrate --in` subtracts.

use super::CliError;
use crate::acquisition::RawSweep;
use crate::io::npy;
use std::io::Write;
use std::path::Path;

/// Write `raw` into `dir` (created); `dark` the daemon's black level of A + B, if known;
/// `reference` its curve's [lag s, value] rows (none while uncalibrated).
pub fn write_sweep(
    dir: &Path,
    raw: &RawSweep,
    dark: Option<f64>,
    reference: &[[f64; 2]],
) -> Result<(), CliError> {
    super::ensure_dir(dir)?;
    if !reference.is_empty() {
        let rows: Vec<f64> = reference.iter().flatten().copied().collect();
        npy::write_f64(&dir.join("reference.npy"), &[reference.len(), 2], &rows)?;
    }
    let shape = [raw.delays.len(), raw.height, raw.width];
    npy::write_f32(&dir.join("sweep.npy"), &shape, &raw.diff)?;
    npy::write_f32(&dir.join("intensity.npy"), &shape, &raw.sum)?;
    let delays: Vec<f64> = raw.delays.iter().map(|d| d.seconds()).collect();
    npy::write_f64(&dir.join("delays.npy"), &[delays.len()], &delays)?;
    let sat: Vec<u8> = raw.saturated.iter().map(|&s| u8::from(s)).collect();
    npy::write_u8(&dir.join("saturated.npy"), &[raw.height, raw.width], &sat)?;
    if let Some(d) = dark {
        let path = dir.join("black_level.toml");
        crate::io::whole::write_whole(&path, |f| {
            writeln!(
                f,
                "# The black level of intensity.npy's A + B (the daemon's noise model), DN.\n\
                 dark_offset_dn = {d:?}"
            )
        })
        .map_err(|e| CliError::Failed(format!("cannot write {}: {e}", path.display())))?;
    }
    Ok(())
}

/// The black level a recorded sweep's folder states (`black_level.toml`), 0 without one.
pub fn black_level(dir: &Path) -> Result<f64, CliError> {
    let path = dir.join("black_level.toml");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0.0),
        Err(e) => return Err(CliError::Input(format!("{}: {e}", path.display()))),
    };
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Black {
        dark_offset_dn: f64,
    }
    let b: Black = toml::from_str(&text).map_err(|e| {
        CliError::Input(format!(
            "{}: {}; allowed: dark_offset_dn = <DN>",
            path.display(),
            e.to_string().trim_end()
        ))
    })?;
    if !(b.dark_offset_dn.is_finite() && (-1e6..=1e9).contains(&b.dark_offset_dn)) {
        return Err(CliError::Input(format!(
            "{}: dark_offset_dn = {}; allowed: -1e6 to 1e9 DN",
            path.display(),
            b.dark_offset_dn
        )));
    }
    Ok(b.dark_offset_dn)
}
