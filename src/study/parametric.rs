//! Figs 9-10: Gaussian, sum-of-sines and Fourier fits (eqs. 24-26, n = 2) of both sources'
//! correlation curves with R^2, and depth RMSE when each fitted model is the reference.

use super::common::{measure, Source};
use super::output::{line_plot, num, Csv, OutputError, Series};
use super::progress::Progress;
use super::Size;
use crate::depth::ml::{MlParams, MlPlan};
use crate::depth::parametric::{fit, Model};
use crate::depth::Validity;
use hw_sim::rng::Rng;
use hw_sim::units::SPEED_OF_LIGHT;
use std::path::Path;

/// Columns of `parametric.csv`.
pub const COLUMNS: [&str; 8] = [
    "source",
    "model",
    "fit_from_s",
    "fit_to_s",
    "r_squared",
    "converged",
    "depth_rmse_m_noiseless",
    "depth_rmse_m_40db",
];

pub fn run(out: &Path, size: Size, seed: u64) -> Result<String, OutputError> {
    let scenarios = if size == Size::Tiny { 10 } else { 200 };
    let mut csv = Csv::new(&COLUMNS);
    let mut progress = Progress::new("parametric", 6);
    let mut lines = String::new();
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
        for model in [Model::Gaussian, Model::Sines, Model::Fourier] {
            let f = fit(model, &r, lo, hi);
            let (r2, conv, rm0, rm40) = match &f {
                Some(f) => {
                    let curve = f.reference(4096).ok();
                    let plan = curve
                        .as_ref()
                        .and_then(|c| MlPlan::new(c, &delays, &MlParams::default()).ok());
                    let rmse = |snr: Option<f64>| -> f64 {
                        let Some(plan) = &plan else { return f64::NAN };
                        let mut scratch = vec![0.0; plan.scratch_len()];
                        let mut rng = Rng::new(seed);
                        let mut se = 0.0;
                        let mut k = 0;
                        for _ in 0..scenarios {
                            let tau = -r.peak_lag() + (0.2 + 0.6 * rng.uniform()) * span;
                            let m = match snr {
                                Some(s) => measure(&r, &delays, tau, 1.0, 0.0, s, &mut rng).0,
                                None => delays.iter().map(|&s| r.eval(s - tau)).collect(),
                            };
                            let e = plan.estimate(&m, None, &mut scratch);
                            if matches!(e.validity, Validity::Valid | Validity::PeakOutsideWindow) {
                                se += (e.path_m - tau * SPEED_OF_LIGHT).powi(2);
                                k += 1;
                            }
                        }
                        (se / k.max(1) as f64).sqrt()
                    };
                    series.push(Series {
                        label: format!("{} fit, R^2 = {:.5}", model.name(), f.r_squared),
                        points: (0..200)
                            .map(|i| lo + (hi - lo) * i as f64 / 199.0)
                            .map(|t| (t * 1e9, f.eval(t)))
                            .collect(),
                        bound: false,
                    });
                    (f.r_squared, f.converged, rmse(None), rmse(Some(40.0)))
                }
                None => (f64::NAN, false, f64::NAN, f64::NAN),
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
            ]);
            lines.push_str(&format!(
                "- {} {}: R^2 = {r2:.6}; depth RMSE with it as the reference, M = 4: {:.4} m noiseless, {:.4} m at 40 dB\n",
                source.name(),
                model.name(),
                rm0,
                rm40
            ));
            progress.tick();
        }
        let name = format!("fits_{}.png", source.name());
        line_plot(
            &out.join(&name),
            &format!("{}: correlation and parametric fits", source.name()),
            "lag (ns)",
            "C (contrast)",
            &series,
        )?;
        lines.push_str(&format!("- ![{name}]({name})\n"));
    }
    csv.write(&out.join("parametric.csv"))?;
    Ok(format!(
        "# parametric (Figs 9-10)\n\nFits by Levenberg–Marquardt over the lags a 40 ns (OpenVLC) or 10 ns (LiFiMAX) \
         sweep meets; depth by `ml` with the fitted model as its reference, measurements from the forward model's \
         curve ({scenarios} delays). Much of the OpenVLC error is a constant (the paper's \"up to constant\"), which \
         calibration's d_o absorbs. Table: `parametric.csv`.\n\n{lines}"
    ))
}
