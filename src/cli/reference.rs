//! `pptof reference`: a source's correlation curve C(x), the estimator's reference.

use super::CliError;
use crate::depth::reference::{centred_lag_grid, correlation_rows, default_lag_grid, LagGrid};
use hw_sim::correlation::Correlation;
use hw_sim::source::Source;
use hw_sim::threshold::{ThresholdCircuit, REFERENCE_HIGH_V};
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// openvlc, lifimax, or csv:PATH (an oscilloscope capture of the lamp's light).
    #[arg(long)]
    source: String,
    /// Full width of the lag window, centred on zero lag, ns [default: the source's main
    /// lobe with margin: 1200 ns for OpenVLC, 200 ns for LiFiMAX, 1000 ns for captures].
    #[arg(long)]
    window_ns: Option<f64>,
    /// Lag step, ps [default: 10 ps, coarser in 10 ps steps to keep at most 20001 rows].
    #[arg(long)]
    step_ps: Option<f64>,
    /// Seed of the source's pseudo-random payload.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output file (NPY, float64 N x 2).
    #[arg(long)]
    out: PathBuf,
}

/// Parse `--source`.
pub fn parse_source(text: &str, seed: u64) -> Result<Source, CliError> {
    match text {
        "openvlc" => Ok(Source::OpenVlc(hw_sim::openvlc::OpenVlc {
            seed,
            ..Default::default()
        })),
        "lifimax" => Ok(Source::LiFiMax(hw_sim::lifimax::LiFiMax {
            seed,
            ..Default::default()
        })),
        t if t.starts_with("csv:") && t.len() > 4 => Ok(Source::Capture {
            path: PathBuf::from(&t[4..]),
            led_tau_s: None,
        }),
        _ => Err(CliError::Input(format!(
            "--source {text}: allowed: openvlc, lifimax, csv:PATH"
        ))),
    }
}

/// The lag grid (first lag, step, count) for a window and optional step, seconds, with
/// both checked as the command's arguments.
pub fn lag_grid(window_s: f64, step_ps: Option<f64>) -> Result<LagGrid, CliError> {
    if !(window_s > 0.0 && window_s <= 1e-3) {
        return Err(CliError::Input(format!(
            "--window-ns {}: allowed: a width in (0, 1e6] ns",
            window_s * 1e9
        )));
    }
    match step_ps {
        Some(p) if p > 0.0 && p.is_finite() && p <= window_s * 1e12 => {
            Ok(centred_lag_grid(window_s, p * 1e-12))
        }
        Some(p) => Err(CliError::Input(format!(
            "--step-ps {p}: allowed: a step in (0, {}] ps",
            window_s * 1e12
        ))),
        None => Ok(default_lag_grid(window_s)),
    }
}

pub fn run(a: Args) -> Result<(), CliError> {
    let source = parse_source(&a.source, a.seed)?;
    let window = a.window_ns.map_or(source.default_window(), |w| w * 1e-9);
    let grid = lag_grid(window, a.step_ps)?;
    let light = source.light()?;
    // Without a scene the RPD chain is ideal: the threshold at the light's mean (V_th = 0 on
    // the AC-coupled signal). `pptof simulate` uses the scene's own RPD chain.
    let circuit = ThresholdCircuit {
        volts_per_unit: 1.0,
        threshold_v: 0.0,
        amplitude_v: REFERENCE_HIGH_V,
        noise_v: 0.0,
        jitter_s: 0.0,
        seed: a.seed,
    };
    let reference = circuit.reference(&light);
    if reference.is_constant() {
        return Err(CliError::Input(format!(
            "--source {}: the light never crosses its mean, so there is no reference to correlate with",
            a.source
        )));
    }
    let c = Correlation::new(&light, &reference);
    let data = correlation_rows(&c.table(grid.0, grid.1, grid.2).values, grid);
    crate::io::npy::write_f64(&a.out, &[grid.2, 2], &data)?;
    eprintln!(
        "pptof: wrote {} rows, lags {:.3} ns to {:.3} ns in {:.0} ps steps, to {}",
        grid.2,
        grid.0 * 1e9,
        -grid.0 * 1e9,
        grid.1 * 1e12,
        a.out.display()
    );
    Ok(())
}
