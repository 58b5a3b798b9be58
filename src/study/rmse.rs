//! Figs 6-7: path RMSE (dB) against measurement SNR for M in {4, 8, 16}, three delay sets and
//! both sources: the paper's estimator in its own setting (a Gaussian pulse on its sample
//! grid, on-grid delays) and `ml` in the honest one (the forward model's curves, off-grid
//! delays), box plots over realisations with the CRLB.

use super::common::{db, delays, measure, Source, SETS};
use super::output::{box_plot, num, quartiles, Csv, OutputError, Series};
use super::progress::Progress;
use super::Size;
use crate::depth::crlb::crlb_path;
use crate::depth::matched_filter::PaperPlan;
use crate::depth::ml::{MlParams, MlPlan};
use crate::depth::{Offset, Validity};
use hw_sim::rng::Rng;
use hw_sim::units::SPEED_OF_LIGHT;
use std::path::Path;

/// Columns of `rmse.csv`.
pub const COLUMNS: [&str; 13] = [
    "source",
    "estimator",
    "m",
    "set",
    "snr_db",
    "rmse_m",
    "rmse_db",
    "q1_db",
    "median_db",
    "q3_db",
    "crlb_m",
    "crlb_db",
    "flagged_fraction",
];

pub fn run(out: &Path, size: Size, seed: u64) -> Result<String, OutputError> {
    let snrs: Vec<f64> = (-3..=10).map(|k| k as f64 * 10.0).collect();
    let (realisations, scenarios) = match size {
        Size::Tiny => (2, 5),
        Size::Default => (8, 25),
        Size::Full => (40, 100),
    };
    let ms = [4usize, 8, 16];
    let mut csv = Csv::new(&COLUMNS);
    let mut progress = Progress::new("rmse", 2 * 2 * ms.len() * SETS.len());
    let mut summary = String::new();
    for source in Source::ALL {
        let (model, model_window) = source.model();
        let (gauss, gauss_window, grid) = source.paper_setting();
        for estimator in ["paper", "ml"] {
            for &m in &ms {
                let mut boxes = Vec::new();
                let mut bound_lines = Vec::new();
                for (si, set) in SETS.iter().enumerate() {
                    let (curve, window, dgrid) = if estimator == "paper" {
                        (&gauss, gauss_window, grid)
                    } else {
                        (&model, model_window, 10e-12)
                    };
                    let ds = delays(set, m, window, dgrid, seed ^ 0x5E7);
                    let paper = (estimator == "paper")
                        .then(|| PaperPlan::new(curve, &ds, Offset::Free).expect("plan"));
                    let ml = (estimator == "ml")
                        .then(|| MlPlan::new(curve, &ds, &MlParams::default()).expect("plan"));
                    let mut scratch = vec![0.0; ml.as_ref().map_or(m, |p| p.scratch_len())];
                    let mut pts = Vec::new();
                    let mut bound = Vec::new();
                    for &snr in &snrs {
                        let mut rng = Rng::new(
                            seed ^ (snr as i64 as u64).wrapping_mul(31)
                                ^ (m as u64) << 8
                                ^ (si as u64) << 16,
                        );
                        let mut per_real = Vec::new();
                        let (mut se_all, mut cb_all, mut flagged, mut total) =
                            (0.0, 0.0, 0usize, 0usize);
                        // The bound over every realisation, for an SNR where none is valid.
                        let mut cb_every = 0.0;
                        for _ in 0..realisations {
                            let mut se = 0.0;
                            let mut count = 0;
                            for _ in 0..scenarios {
                                // The paper's setting keeps the pulse well inside the sampled span
                                // (its delays span the whole pulse); ml takes the middle 80 %.
                                let pos = if estimator == "paper" {
                                    0.3 + 0.4 * rng.uniform()
                                } else {
                                    0.1 + 0.8 * rng.uniform()
                                };
                                let mut tau = -curve.peak_lag() + pos * (ds[m - 1] - ds[0]) + ds[0];
                                let a = if estimator == "paper" {
                                    1.0
                                } else {
                                    1.0 + rng.uniform()
                                };
                                if estimator == "paper" {
                                    tau = (tau / grid).round() * grid; // on the grid: its setting
                                }
                                let (meas, sigma) = measure(curve, &ds, tau, a, 0.0, snr, &mut rng);
                                let est = match (&paper, &ml) {
                                    (Some(p), _) => p.estimate(&meas, Some(sigma)),
                                    (_, Some(p)) => p.estimate(&meas, Some(sigma), &mut scratch),
                                    _ => unreachable!(),
                                };
                                total += 1;
                                let bound = crlb_path(curve, &ds, tau, a, sigma, Offset::Free);
                                cb_every += bound.map_or(0.0, |c| c * c);
                                let ok = matches!(
                                    est.validity,
                                    Validity::Valid | Validity::PeakOutsideWindow
                                );
                                if !ok {
                                    flagged += 1;
                                    continue;
                                }
                                let e2 = (est.path_m - tau * SPEED_OF_LIGHT).powi(2);
                                se += e2;
                                se_all += e2;
                                count += 1;
                                if let Some(c) = bound {
                                    cb_all += c * c;
                                }
                            }
                            if count > 0 {
                                per_real.push(db((se / count as f64).sqrt()));
                            }
                        }
                        let valid = (total - flagged).max(1) as f64;
                        let rmse = (se_all / valid).sqrt();
                        // Over the valid realisations, as the RMSE is; where none is valid (the
                        // lowest SNRs), over all of them rather than a 0 drawn at -300 dB.
                        let crlb = if total > flagged {
                            (cb_all / valid).sqrt()
                        } else {
                            (cb_every / total.max(1) as f64).sqrt()
                        };
                        let q = quartiles(&per_real);
                        csv.push(vec![
                            source.name().into(),
                            estimator.into(),
                            m.to_string(),
                            set.to_string(),
                            format!("{snr}"),
                            num(rmse),
                            num(db(rmse)),
                            num(q[1]),
                            num(q[2]),
                            num(q[3]),
                            num(crlb),
                            num(db(crlb)),
                            num(flagged as f64 / total.max(1) as f64),
                        ]);
                        pts.push((snr, q));
                        bound.push((snr, db(crlb)));
                    }
                    boxes.push((set.to_string(), pts));
                    bound_lines.push(Series {
                        label: format!("CRLB, {set}"),
                        points: bound,
                        bound: true,
                    });
                    progress.tick();
                }
                let name = format!("rmse_{}_{estimator}_m{m}.png", source.name());
                box_plot(
                    &out.join(&name),
                    &format!(
                        "{} {estimator}, M = {m}: path RMSE over realisations",
                        source.name()
                    ),
                    "measurement SNR (dB)",
                    "path RMSE (dB, 10 log10 m)",
                    &boxes,
                    &bound_lines[..1],
                )?;
                summary.push_str(&format!("- ![{name}]({name})\n"));
            }
        }
    }
    csv.write(&out.join("rmse.csv"))?;
    Ok(format!(
        "# rmse (Figs 6-7)\n\nPath RMSE in dB (10 log10 of metres, as the paper) against measurement SNR \
         (mean s^2 / sigma^2), {realisations} realisations of {scenarios} random delays per cell. `paper`: eqs. 16-19 \
         in the paper's own setting (a Gaussian pulse, sigma 44.8 ns for OpenVLC and 10 ns for LiFiMAX, on its \
         sample grid, with on-grid delays spanning +-4 sigma); `ml`: the forward model's curves with off-grid \
         delays (OpenVLC over 600 ns, LiFiMAX over 10 ns). Exact results (0 m) are drawn at -300 dB; where no realisation is valid (the lowest SNRs) the \
         bound is over all of them. Table: \
         `rmse.csv`; boxes are the quartiles and extremes over realisations, the line the CRLB (first set).\n\n{summary}"
    ))
}
