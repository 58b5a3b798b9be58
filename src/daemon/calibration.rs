//! The daemon's calibration: the reference curve the depth stage estimates against, which
//! a bench may not have yet. A daemon whose `[calibration] reference` file does not exist
//! starts **uncalibrated**: raw sweeps, recording and the calibration sweep run, depth is
//! refused with the reason, and `set_reference` (what `pptof calibrate --live` sends once
//! it has measured the curve over a plane) writes the file and swaps a new stage in
//! without a restart.
//!
//! The depth offset d_o (eq. 21) comes with a calibration: it is written beside the curve
//! as `<reference>.toml` (`depth_offset_m = ...`), and read from there at start unless the
//! config states `[calibration] depth_offset_m` (which then wins, as it does over the scene
//! file's).
//!
//! The sensor's noise model is kept the same way: a `[sensor] file` not written yet means
//! the `[sensor]` keys' model until `set_noise` (what `pptof calibrate noise --live` sends
//! after its dark and flat sweeps) writes the file whole and swaps in a stage whose
//! detection and CRLB use the measured model.

use crate::depth::noise::SensorNoise;
use crate::depth::reference::ReferenceCurve;
use crate::io::whole::partial_path;
use crate::stage::Stage;
use pptof_protocol::setup::Setup;
use pptof_protocol::status::CalibrationStatus;
use serde::Deserialize;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, RwLock};

/// The stage the depth workers run now, with the setup it was built from.
#[derive(Debug)]
pub struct Current {
    /// The setup the clients are told (its reference empty while uncalibrated).
    pub setup: Setup,
    /// The stage; `None` while uncalibrated.
    pub stage: Option<Arc<Stage>>,
    /// Bumped at every swap: a worker rebuilds its buffers when it sees a new one.
    pub generation: u64,
}

/// Where the current stage is kept: read by the depth workers once per sweep and by the
/// server, replaced by `set_reference`.
#[derive(Debug, Default)]
pub struct Slot {
    current: RwLock<Option<Arc<Current>>>,
    /// `[calibration] reference`: where a calibration is read from and written to (None:
    /// the simulated world's own curve, nowhere to write one).
    pub reference: Option<PathBuf>,
    /// `[calibration] depth_offset_m` when the config states it: it wins over a
    /// calibration's d_o, now and at every start.
    pub fixed_offset_m: Option<f64>,
    /// `[sensor] file`: where a measured noise model is read from and written to.
    pub noise_file: Option<PathBuf>,
    /// Held while a calibration replaces the stage, so two at once do not lose one.
    update: Mutex<()>,
}

impl Slot {
    /// The current stage (`None` only before the daemon has prepared it).
    pub fn get(&self) -> Option<Arc<Current>> {
        self.current
            .read()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Put `setup` and its stage (if calibrated) in place; returns the new generation.
    pub fn replace(&self, setup: Setup, stage: Option<Arc<Stage>>) -> u64 {
        let mut g = self.current.write().unwrap_or_else(|p| p.into_inner());
        let generation = g.as_ref().map_or(0, |c| c.generation + 1);
        *g = Some(Arc::new(Current {
            setup,
            stage,
            generation,
        }));
        generation
    }
}

/// Why depth is refused on a daemon without its reference, and what to do about it.
pub fn uncalibrated_note(path: &Path) -> String {
    format!(
        "uncalibrated: the reference {} does not exist yet; run the calibration sweep over a \
         plane with `pptof calibrate --live --plane PLANE.toml` (docs/calibrate.md)",
        path.display()
    )
}

/// The noise model `noise` (None: the residual) and where it came from, in words: "2.50
/// e-/DN, read noise 7.00 e-, dark 128.0 DN, measured (/var/lib/pptof/noise.toml)".
pub fn noise_summary(noise: Option<&SensorNoise>, file: Option<&Path>) -> String {
    let Some(n) = noise else {
        return "each pixel's fit residual ([sensor] noise = \"residual\")".into();
    };
    format!(
        "{:.3} e-/DN, read noise {:.2} e-, dark {:.1} DN, {}",
        n.electrons_per_dn,
        n.read_noise_e,
        n.dark_offset_dn,
        match file {
            Some(p) if p.is_file() => format!("measured ({})", p.display()),
            Some(p) => format!(
                "from the [sensor] keys ({} not measured yet: `pptof calibrate noise --live`)",
                p.display()
            ),
            None => "from the [sensor] keys".into(),
        }
    )
}

/// What the status says of the calibration in `slot` now.
pub fn status(slot: &Slot) -> CalibrationStatus {
    let current = slot.get();
    let calibrated = current.as_ref().is_some_and(|c| c.stage.is_some());
    CalibrationStatus {
        calibrated,
        reference: slot.reference.clone(),
        rows: current.as_ref().map_or(0, |c| c.setup.reference.len()),
        depth_offset_m: current.as_ref().map_or(0.0, |c| c.setup.depth_offset_m),
        note: match (&slot.reference, calibrated) {
            (Some(p), false) => Some(uncalibrated_note(p)),
            _ => None,
        },
        noise: noise_summary(
            current
                .as_ref()
                .and_then(|c| c.setup.noise.map(SensorNoise::from))
                .as_ref(),
            slot.noise_file.as_deref(),
        ),
        noise_file: slot.noise_file.clone(),
    }
}

/// `set_reference`: check the curve, build the stage from it (before anything is
/// written, so a curve the stage refuses leaves all as it was), write it whole where the
/// config says and swap the stage in; the next sweep is estimated with it. The result
/// names the file, its rows and the d_o in use; an error is (kind, message).
pub fn take(
    slot: &Slot,
    rows: &[[f64; 2]],
    depth_offset_m: f64,
) -> Result<serde_json::Value, (&'static str, String)> {
    let Some(path) = slot.reference.as_ref() else {
        return Err((
            "bad_request",
            "[calibration] reference is not set in the daemon's config: nowhere to keep a \
             calibration (this bench estimates against its simulated world's own curve)"
                .into(),
        ));
    };
    check(rows, depth_offset_m).map_err(|e| ("bad_request", e))?;
    let _one = slot.update.lock().unwrap_or_else(|p| p.into_inner());
    let Some(current) = slot.get() else {
        return Err(("shutting_down", "the depth stage is not prepared".into()));
    };
    let mut setup = current.setup.clone();
    setup.reference = rows.to_vec();
    setup.depth_offset_m = slot.fixed_offset_m.unwrap_or(depth_offset_m);
    let t = std::time::Instant::now();
    let stage = Stage::new(setup.clone()).map_err(|e| ("bad_request", e.to_string()))?;
    write(path, rows, depth_offset_m).map_err(|e| ("write_failed", e))?;
    let generation = slot.replace(setup.clone(), Some(Arc::new(stage)));
    tracing::info!(
        "calibrated: {} rows written to {} (d_o {:.4} m{}); the depth stage took it in {:.0} ms",
        rows.len(),
        path.display(),
        setup.depth_offset_m,
        if slot.fixed_offset_m.is_some() {
            format!(", the config's; the calibration measured {depth_offset_m:.4} m")
        } else {
            String::new()
        },
        t.elapsed().as_secs_f64() * 1e3
    );
    Ok(serde_json::json!({
        "reference": path.display().to_string(),
        "offset_file": offset_path(path).display().to_string(),
        "rows": rows.len(),
        "depth_offset_m": setup.depth_offset_m,
        "calibrated_depth_offset_m": depth_offset_m,
        "generation": generation,
    }))
}

/// `set_noise`: check the model, rebuild the stage with it (if calibrated; before anything
/// is written), write it whole to `[sensor] file` and swap it in; from the next sweep on,
/// detection and the CRLB use it. The result names the file and the model in use.
pub fn take_noise(
    slot: &Slot,
    noise: SensorNoise,
    comment: &str,
) -> Result<serde_json::Value, (&'static str, String)> {
    let Some(path) = slot.noise_file.as_ref() else {
        return Err((
            "bad_request",
            "[sensor] file is not set in the daemon's config: nowhere to keep a noise model \
             (set it, e.g. file = \"/var/lib/pptof/noise.toml\", and restart)"
                .into(),
        ));
    };
    noise
        .check()
        .map_err(|e| ("bad_request", format!("the noise model: {e}")))?;
    let _one = slot.update.lock().unwrap_or_else(|p| p.into_inner());
    let Some(current) = slot.get() else {
        return Err(("shutting_down", "the depth stage is not prepared".into()));
    };
    if current.setup.noise.is_none() {
        return Err((
            "bad_request",
            "[sensor] noise = \"residual\": the daemon takes each pixel's noise from its fit \
             residual, not from a model (set noise = \"model\" and restart to use one)"
                .into(),
        ));
    }
    let mut setup = current.setup.clone();
    setup.noise = Some(noise.into());
    let stage = match current.stage {
        Some(_) => Some(Arc::new(
            Stage::new(setup.clone()).map_err(|e| ("bad_request", e.to_string()))?,
        )),
        None => None,
    };
    let text = noise.to_toml(comment);
    crate::io::whole::write_whole(path, |f| f.write_all(text.as_bytes()))
        .map_err(|e| ("write_failed", format!("{}: {e}", path.display())))?;
    let generation = slot.replace(setup, stage);
    tracing::info!(
        "noise model measured: {} written to {}; detection and the CRLB use it from the next sweep",
        noise_summary(Some(&noise), None),
        path.display()
    );
    Ok(serde_json::json!({
        "noise_file": path.display().to_string(),
        "noise": noise,
        "generation": generation,
    }))
}

/// The d_o file written beside a reference: `reference.npy` -> `reference.toml`.
pub fn offset_path(reference: &Path) -> PathBuf {
    reference.with_extension("toml")
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct OffsetFile {
    depth_offset_m: f64,
}

/// The d_o a calibration wrote beside `reference`, if it did; a file that is there but
/// unreadable is an error naming it.
pub fn read_offset(reference: &Path) -> Result<Option<f64>, String> {
    let p = offset_path(reference);
    let text = match std::fs::read_to_string(&p) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(format!("{}: {e}", p.display())),
    };
    let f: OffsetFile = toml::from_str(&text).map_err(|e| {
        format!(
            "{}: {}; allowed: depth_offset_m = <metres>, as `pptof calibrate` writes it",
            p.display(),
            e.to_string().trim_end()
        )
    })?;
    if !(f.depth_offset_m.is_finite() && f.depth_offset_m.abs() <= 100.0) {
        return Err(format!(
            "{}: depth_offset_m = {}; allowed: -100 to 100 m",
            p.display(),
            f.depth_offset_m
        ));
    }
    Ok(Some(f.depth_offset_m))
}

/// A calibration sent by a client, checked: a curve the estimator can use (at least four
/// rows, lags strictly increasing, every value finite) and a finite d_o within 100 m.
pub fn check(rows: &[[f64; 2]], depth_offset_m: f64) -> Result<(), String> {
    if !(depth_offset_m.is_finite() && depth_offset_m.abs() <= 100.0) {
        return Err(format!(
            "depth_offset_m {depth_offset_m}: allowed: -100 to 100 m"
        ));
    }
    let flat: Vec<f64> = rows.iter().flatten().copied().collect();
    ReferenceCurve::from_rows(&flat)
        .map(|_| ())
        .map_err(|e| format!("reference: {e}"))
}

/// Write the curve and its d_o whole: both files written beside their targets first, then
/// renamed over them, so a full disk leaves the old calibration (or none), never half of
/// one.
pub fn write(reference: &Path, rows: &[[f64; 2]], depth_offset_m: f64) -> Result<(), String> {
    let offset = offset_path(reference);
    let (npy_part, toml_part) = (partial_path(reference), partial_path(&offset));
    let flat: Vec<f64> = rows.iter().flatten().copied().collect();
    let written = (|| {
        crate::io::npy::write_f64(&npy_part, &[rows.len(), 2], &flat).map_err(|e| e.to_string())?;
        crate::io::whole::write_whole(&toml_part, |f| {
            writeln!(
                f,
                "# The depth offset d_o (m) calibrated with {}.\ndepth_offset_m = {depth_offset_m:?}",
                reference
                    .file_name()
                    .map_or("the reference".into(), |n| n.to_string_lossy())
            )
        })
        .map_err(|e| format!("{}: {e}", offset.display()))?;
        std::fs::rename(&npy_part, reference)
            .map_err(|e| format!("{}: {e}", reference.display()))?;
        std::fs::rename(&toml_part, &offset).map_err(|e| format!("{}: {e}", offset.display()))
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&npy_part);
        let _ = std::fs::remove_file(&toml_part);
    }
    written
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A calibration is written whole and read back; a bad d_o file names itself; a curve
    /// the estimator cannot use is refused before anything is written.
    #[test]
    fn a_calibration_is_written_whole_and_checked() {
        let dir = tempfile::tempdir().unwrap();
        let r = dir.path().join("reference.npy");
        let rows: Vec<[f64; 2]> = (0..8)
            .map(|i| [i as f64 * 1e-9, (i as f64).sin()])
            .collect();
        assert_eq!(read_offset(&r), Ok(None));
        check(&rows, 4.5).unwrap();
        write(&r, &rows, 4.5).unwrap();
        let a = crate::io::npy::read(&r).unwrap();
        assert_eq!(a.shape, vec![8, 2]);
        assert_eq!(a.data, rows.iter().flatten().copied().collect::<Vec<_>>());
        assert_eq!(read_offset(&r), Ok(Some(4.5)));
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names.len(), 2, "{names:?}");
        std::fs::write(offset_path(&r), "depth_offset = 1\n").unwrap();
        let e = read_offset(&r).unwrap_err();
        assert!(e.contains("reference.toml") && e.contains("allowed"), "{e}");
        let mut back = rows.clone();
        back.swap(2, 3);
        assert!(check(&back, 4.5).unwrap_err().contains("reference"));
        assert!(check(&rows[..2], 4.5).is_err());
        assert!(check(&rows, f64::NAN)
            .unwrap_err()
            .contains("depth_offset_m"));
        let mut nan = rows.clone();
        nan[4][1] = f64::NAN;
        assert!(check(&nan, 4.5).is_err());
    }
}
