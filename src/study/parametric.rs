//! Figs 9-10: Gaussian, sum-of-sines and Fourier fits (eqs. 24-26, n = 2) of both sources'
//! correlation curves with R^2, and depth RMSE when each fitted model is the reference.

use super::common::{measure, Source};
use super::output::{line_plot, num, paper_table, Csv, OutputError, Scale, Series};
use super::progress::Progress;
use super::Size;
use crate::depth::ml::{MlParams, MlPlan};
use crate::depth::parametric::{fit, Model};
use crate::depth::Validity;
use pptof_base::rng::Rng;
use pptof_base::units::SPEED_OF_LIGHT;
use std::path::Path;

/// Columns of `parametric.csv`.
pub const COLUMNS: [&str; 10] = [
    "source",
    "model",
    "fit_from_s",
    "fit_to_s",
    "r_squared",
    "converged",
    "depth_rmse_m_noiseless",
    "depth_rmse_m_40db",
    "valid_fraction_noiseless",
    "valid_fraction_40db",
];

/// Length: one study's steps in order (fit, estimate, tabulate, plot), as the paper's
/// figure reads.
pub fn run(out: &Path, size: Size, seed: u64) -> Result<String, OutputError> {
    let scenarios = if size == Size::Tiny { 10 } else { 200 };
    let mut csv = Csv::new(&COLUMNS);
    let mut progress = Progress::new("parametric", 6);
    let mut lines = String::new();
    let mut rows = Vec::new();
    for source in Source::ALL {
        let (r, _) = source.model();
        // The windows the paper fits over (section VI-C: about 45 ns for OpenVLC) and the
        // LiFiMAX lobe.
        let span = if source == Source::OpenVlc {
            40e-9
        } else {
            10e-9
        };
        let reach = span + 0.5 * r.main_lobe_width();
        let (lo, hi) = (r.peak_lag() - reach, r.peak_lag() + reach);
        let mut series = vec![Series {
            label: "forward model".into(),
            points: r
                .lags()
                .iter()
                .zip(r.values())
                .filter(|(&t, _)| t >= lo && t <= hi)
                .step_by(4)
                .map(|(&t, &v)| (t * 1e9, v))
                .collect(),
            bound: true,
        }];
        let delays: Vec<f64> = (0..4).map(|i| i as f64 * span / 3.0).collect();
        let mut residuals = Vec::new();
        for (model_index, model) in [Model::Gaussian, Model::Sines, Model::Fourier]
            .into_iter()
            .enumerate()
        {
            let f = fit(model, &r, lo, hi);
            let (r2, conv, (rm0, v0), (rm40, v40)) = match &f {
                Some(f) => {
                    let curve = f.reference(4096).ok();
                    let plan = curve
                        .as_ref()
                        .and_then(|c| MlPlan::new(c, &delays, &MlParams::default()).ok());
                    // RMSE over the valid estimates and their fraction (NaN if none is valid).
                    // Both runs tell the estimator the noise of a 40 dB measurement: with
                    // M = 4 and three unknowns its own residual has one degree of freedom
                    // and gives no bound, so it would mark every pixel invalid.
                    let rmse = |snr: Option<f64>| -> (f64, f64) {
                        let Some(plan) = &plan else {
                            return (f64::NAN, 0.0);
                        };
                        let mut scratch = vec![0.0; plan.scratch_len()];
                        let mut rng = Rng::new(seed);
                        let mut se = 0.0;
                        let mut k = 0;
                        for _ in 0..scenarios {
                            let tau = -r.peak_lag() + (0.2 + 0.6 * rng.uniform()) * span;
                            let (noisy, sigma) =
                                measure(&r, &delays, tau, 1.0, 0.0, 40.0, &mut rng);
                            let m = match snr {
                                Some(_) => noisy,
                                None => delays.iter().map(|&s| r.eval(s - tau)).collect(),
                            };
                            let e = plan.estimate(&m, Some(sigma), &mut scratch);
                            if matches!(e.validity, Validity::Valid | Validity::PeakOutsideWindow) {
                                se += (e.path_m - tau * SPEED_OF_LIGHT).powi(2);
                                k += 1;
                            }
                        }
                        let rmse = if k == 0 {
                            f64::NAN
                        } else {
                            (se / k as f64).sqrt()
                        };
                        (rmse, k as f64 / scenarios as f64)
                    };
                    // Fits that match the curve lie on one another: each model's markers sit at
                    // its own third of the steps, so every one shows; their differences are
                    // in the residual plot.
                    let k = model_index as f64 / 3.0;
                    let at = |i: usize| lo + (hi - lo) * ((i as f64 + k) / 60.0).min(1.0);
                    series.push(Series {
                        label: format!("{} fit, R^2 = {:.5}", model.name(), f.r_squared),
                        points: (0..60).map(at).map(|t| (t * 1e9, f.eval(t))).collect(),
                        bound: false,
                    });
                    residuals.push(Series {
                        label: format!("{} fit - forward model", model.name()),
                        points: (0..200)
                            .map(|i| lo + (hi - lo) * i as f64 / 199.0)
                            .map(|t| (t * 1e9, f.eval(t) - r.eval(t)))
                            .collect(),
                        bound: false,
                    });
                    (f.r_squared, f.converged, rmse(None), rmse(Some(40.0)))
                }
                None => (f64::NAN, false, (f64::NAN, 0.0), (f64::NAN, 0.0)),
            };
            csv.push(vec![
                source.name().into(),
                model.name().into(),
                num(lo),
                num(hi),
                format!("{r2:.6}"),
                conv.to_string(),
                num(rm0),
                num(rm40),
                num(v0),
                num(v40),
            ]);
            lines.push_str(&format!(
                "- {} {}: R^2 = {r2:.6}; depth RMSE with it as the reference, M = 4: {:.4} m noiseless ({:.0} % valid), \
                 {:.4} m at 40 dB ({:.0} % valid)\n",
                source.name(),
                model.name(),
                rm0,
                100.0 * v0,
                rm40,
                100.0 * v40
            ));
            let fit_verdict = if r2 >= 0.9999 {
                "reproduced: R^2 at least 0.9999"
            } else if r2 >= 0.999 {
                "close: R^2 between 0.999 and 0.9999"
            } else {
                "not reproduced: the model does not fit this curve"
            };
            let verdict = if v40 == 0.0 {
                format!(
                    "{fit_verdict}; no depth: every estimate is flagged, the sweep's window fixes no \
                     delay on this lobe"
                )
            } else {
                fit_verdict.to_string()
            };
            rows.push([
                format!("{} {}", source.name(), model.name()),
                "R^2 = 0.9999 in almost all cases; depth up to a constant".into(),
                format!(
                    "R^2 = {r2:.5}; noiseless depth RMSE {rm0:.4} m ({:.0} % valid)",
                    100.0 * v0
                ),
                format!(
                    "depth RMSE {rm40:.4} m at 40 dB ({:.0} % valid)",
                    100.0 * v40
                ),
                verdict,
            ]);
            progress.tick();
        }
        let name = format!("fits_{}.png", source.name());
        line_plot(
            &out.join(&name),
            &format!("{}: correlation and parametric fits", source.name()),
            ("lag (ns)", "C (contrast)"),
            &series,
            Scale::Linear,
        )?;
        lines.push_str(&format!("- ![{name}]({name})\n"));
        let name = format!("fits_{}_residual.png", source.name());
        line_plot(
            &out.join(&name),
            &format!("{}: fit minus forward model", source.name()),
            ("lag (ns)", "C difference (contrast)"),
            &residuals,
            Scale::Linear,
        )?;
        lines.push_str(&format!("- ![{name}]({name})\n"));
    }
    csv.write(&out.join("parametric.csv"))?;
    Ok(format!(
        "# parametric (Figs 9-10)\n\nFits by Levenberg–Marquardt over the lags a 40 ns (OpenVLC) or 10 ns (LiFiMAX) \
         sweep meets; depth by `ml` with the fitted model as its reference, measurements from the forward model's \
         curve ({scenarios} delays). Much of the OpenVLC error is a constant (the paper's \"up to constant\"), which \
         calibration's d_o absorbs. Table: `parametric.csv`.\n\n## Against the paper\n\nThe paper's setting is the \
         fit to the noiseless curve (its Fig. 9) and depth from noiseless samples; the realistic one adds noise at \
         40 dB (M = 4 uniform delays).\n\n{}\n{lines}",
        paper_table(&rows)
    ))
}
