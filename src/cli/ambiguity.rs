//! `pptof depth`'s distant-hypothesis test (docs/depth.md, "Surfaces beyond the window"):
//! its options, the delays the scene's surfaces can produce, and what the JSON line says of
//! it.

use super::CliError;
use crate::depth::frame::Estimator;
use crate::depth::placement::Placement;
use std::path::Path;

/// `--ambiguity`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum AmbiguityArg {
    /// The distant-hypothesis test at --ambiguity-false-alarm.
    Test,
    /// None: the window's own maximum is taken whatever lies beyond it.
    Off,
}

/// `A,B` as two finite numbers with A <= B.
pub fn parse_pair(text: &str) -> Result<(f64, f64), String> {
    let bad = || format!("{text:?}: allowed: two numbers NEAR,FAR with 0 <= NEAR <= FAR");
    let (a, b) = text.split_once(',').ok_or_else(bad)?;
    let (a, b): (f64, f64) = (
        a.trim().parse().map_err(|_| bad())?,
        b.trim().parse().map_err(|_| bad())?,
    );
    if a.is_finite() && b.is_finite() && 0.0 <= a && a <= b {
        Ok((a, b))
    } else {
        Err(bad())
    }
}

/// The distant-hypothesis test for the JSON line: off, or its rate, how alike the window's
/// targets and the closest other lobe look and the SNR a target needs; said on stderr too
/// when that leaves nearly every pixel ambiguous.
pub fn ambiguity_note(estimator: &Estimator, rate: Option<f64>) -> serde_json::Value {
    let (Estimator::Ml(plan), Some(rate)) = (estimator, rate) else {
        return serde_json::json!("off");
    };
    match plan.distant_closest() {
        None => serde_json::json!({"rate": rate, "rivals": 0}),
        Some((rho, snr)) => {
            if rho > 0.999 {
                eprintln!(
                    "pptof: these delays cannot tell a target from another lobe of the \
                     correlation (correlation {rho:.5}): a pixel needs an SNR of {snr:.0} to \
                     be valid, so nearly all will be ambiguous (validity 10); sweep across the \
                     lobe spacing or state --surfaces-m"
                );
            }
            serde_json::json!({"rate": rate, "closest_rival": rho, "snr_needed": snr})
        }
    }
}

/// The total paths (metres) the scene can produce, for the distant-hypothesis test: with
/// --geometry from the camera itself (the shortest path the bench allows) to the farthest
/// surface of --surfaces-m, if given; None without --geometry.
pub fn surface_paths(
    geometry: Option<&Path>,
    surfaces_m: Option<(f64, f64)>,
    w: usize,
    h: usize,
) -> Result<Option<(f64, f64)>, CliError> {
    let Some(scene) = geometry else {
        return match surfaces_m {
            Some(_) => Err(CliError::Input(
                "--surfaces-m: needs --geometry (the bench that turns depths into paths)".into(),
            )),
            None => Ok(None),
        };
    };
    let cfg = hw_sim::scene::SceneConfig::load(scene)?;
    if (cfg.camera.width, cfg.camera.height) != (w, h) {
        return Ok(None);
    }
    let p = Placement::from_scene(&cfg, None);
    let (near, far) = surfaces_m.unwrap_or((0.0, f64::INFINITY));
    let (lo, hi) = p.path_bounds(near, if far.is_finite() { far } else { 0.0 });
    Ok(Some((lo, if far.is_finite() { hi } else { f64::INFINITY })))
}
