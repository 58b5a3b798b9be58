//! Fig. 8: estimated-depth SNR against measurement SNR, for OpenVLC and LiFiMAX, M in
//! {4, 8, 16} and the three delay sets, in both settings of `rmse`: the paper's matched
//! filter (eqs. 16-19) on its Gaussian pulse with on-grid truth, and `ml` on the forward
//! model's curves with off-grid truth. Depth SNR = 10 log10(sum d^2 / sum (d^ - d)^2) over
//! the realisations, d the total path.

use super::common::{delays, measure, Source, SETS};
use super::output::{line_plot, num, paper_table, Csv, OutputError, Scale, Series};
use super::progress::Progress;
use super::Size;
use crate::depth::matched_filter::PaperPlan;
use crate::depth::ml::{MlParams, MlPlan};
use crate::depth::{Offset, Validity};
use pptof_base::rng::Rng;
use pptof_base::units::SPEED_OF_LIGHT;
use std::path::Path;

/// Columns of `snr.csv`.
pub const COLUMNS: [&str; 7] = [
    "source",
    "estimator",
    "m",
    "set",
    "measurement_snr_db",
    "depth_snr_db",
    "flagged_fraction",
];

pub fn run(out: &Path, size: Size, seed: u64) -> Result<String, OutputError> {
    let n = match size {
        Size::Tiny => 10,
        Size::Default => 200,
        Size::Full => 1000,
    };
    let snrs: Vec<f64> = (-3..=10).map(|k| k as f64 * 10.0).collect();
    let mut csv = Csv::new(&COLUMNS);
    let mut progress = Progress::new("snr", 2 * 2 * 3);
    let mut lines = String::new();
    let mut rows = Vec::new();
    for source in Source::ALL {
        let (model, model_window) = source.model();
        let (gauss, gauss_window, grid) = source.paper_setting();
        for estimator in ["paper", "ml"] {
            let paper = estimator == "paper";
            let (r, window, dgrid) = if paper {
                (&gauss, gauss_window, grid)
            } else {
                (&model, model_window, 10e-12)
            };
            let mut series = Vec::new();
            for m in [4usize, 8, 16] {
                for set in SETS {
                    let ds = delays(set, m, window, dgrid, seed ^ 0x5E7);
                    let paper_plan =
                        paper.then(|| PaperPlan::new(r, &ds, Offset::Free).expect("plan"));
                    let ml =
                        (!paper).then(|| MlPlan::new(r, &ds, &MlParams::default()).expect("plan"));
                    let mut scratch = vec![0.0; ml.as_ref().map_or(m, |p| p.scratch_len())];
                    let mut pts = Vec::new();
                    for &snr in &snrs {
                        let mut rng = Rng::new(seed ^ (snr as i64 as u64) << 4 ^ m as u64);
                        let (mut sig, mut err, mut flagged) = (0.0, 0.0, 0);
                        for _ in 0..n {
                            // As in `rmse`: the paper's truth on its grid, well inside the
                            // sampled span; ml's anywhere in the middle 80 % of the window.
                            let (tau, a) = if paper {
                                let pos = 0.3 + 0.4 * rng.uniform();
                                let t = -r.peak_lag() + pos * (ds[m - 1] - ds[0]) + ds[0];
                                ((t / grid).round() * grid, 1.0)
                            } else {
                                let t = -r.peak_lag() + (0.1 + 0.8 * rng.uniform()) * window;
                                (t, 1.0 + rng.uniform())
                            };
                            let (meas, sigma) = measure(r, &ds, tau, a, 0.0, snr, &mut rng);
                            let e = match (&paper_plan, &ml) {
                                (Some(p), _) => p.estimate(&meas, Some(sigma)),
                                (_, Some(p)) => p.estimate(&meas, Some(sigma), &mut scratch),
                                _ => unreachable!(),
                            };
                            if !matches!(e.validity, Validity::Valid | Validity::PeakOutsideWindow)
                            {
                                flagged += 1;
                                continue;
                            }
                            let d = tau * SPEED_OF_LIGHT;
                            sig += d * d;
                            err += (e.path_m - d).powi(2);
                        }
                        // An exact estimate everywhere has no finite depth SNR: the table
                        // says inf, the plot leaves the point out.
                        let depth_snr = 10.0 * (sig / err).log10();
                        csv.push(vec![
                            source.name().into(),
                            estimator.into(),
                            m.to_string(),
                            set.into(),
                            format!("{snr}"),
                            num(depth_snr),
                            num(flagged as f64 / n as f64),
                        ]);
                        pts.push((snr, depth_snr));
                    }
                    rows.push(((source, estimator, m, set), pts.clone()));
                    series.push(Series {
                        label: format!("M = {m}, {set}"),
                        points: pts,
                        bound: false,
                    });
                }
                progress.tick();
            }
            let name = format!("snr_{}_{estimator}.png", source.name());
            let setting = if paper {
                "paper's matched filter, on-grid truth"
            } else {
                "ml, off-grid truth"
            };
            line_plot(
                &out.join(&name),
                &format!("{}: estimated-depth SNR ({setting})", source.name()),
                ("measurement SNR (dB)", "depth SNR (dB)"),
                &series,
                Scale::Linear,
            )?;
            lines.push_str(&format!("- ![{name}]({name})\n"));
        }
    }
    csv.write(&out.join("snr.csv"))?;
    let table = paper_table(&table_rows(&rows));
    Ok(format!(
        "# snr (Fig. 8)\n\nEstimated-depth SNR, 10 log10(sum d^2 / sum (d^ - d)^2) over {n} random delays, against \
         measurement SNR, in the two settings of `rmse`: `paper`, eqs. 16-19 on the paper's Gaussian pulse with the \
         true delay on its sample grid, and `ml` with off-grid delays (OpenVLC over 600 ns, LiFiMAX over 10 ns). \
         Flagged pixels (no signal) are left out and counted in `snr.csv`; where every estimate is exact the depth \
         SNR is infinite (`inf` in the table, no point in the plot).\n\n## Against the paper\n\nThe paper's Fig. 8 (OpenVLC) shows the estimated-depth \
         SNR constant above 0 dB of measurement SNR. Each row gives the depth SNR at 0, 20 and 100 dB. The paper's \
         estimator plateaus where its inner product is biased (see `rmse`): the error stops falling with the noise \
         at the bias; `ml` has no bias and rises 10 dB per 10 dB.\n\n{table}\n{lines}"
    ))
}

/// A cell of the study: source, estimator, M and delay set.
type Cell = (Source, &'static str, usize, &'static str);

/// Depth SNR at 0, 20 and 100 dB of measurement SNR, dB ("inf" where exact).
fn at(pts: &[(f64, f64)], snr: f64) -> f64 {
    pts.iter().find(|p| p.0 == snr).map_or(f64::NAN, |p| p.1)
}

fn show(v: f64) -> String {
    if v.is_infinite() {
        "exact".into()
    } else if v.is_nan() {
        "all flagged".into()
    } else {
        format!("{v:.0}")
    }
}

/// The table's rows: one per source, set and M.
fn table_rows(cells: &[(Cell, Vec<(f64, f64)>)]) -> Vec<[String; 5]> {
    let find = |key: Cell| {
        cells
            .iter()
            .find(|(k, _)| *k == key)
            .map_or(&[][..], |(_, v)| v.as_slice())
    };
    let three = |p: &[(f64, f64)]| {
        format!(
            "{} / {} / {} dB",
            show(at(p, 0.0)),
            show(at(p, 20.0)),
            show(at(p, 100.0))
        )
    };
    let mut rows = Vec::new();
    for source in Source::ALL {
        for set in SETS {
            for m in [4usize, 8, 16] {
                let paper = find((source, "paper", m, set));
                let ml = find((source, "ml", m, set));
                let (p20, p100) = (at(paper, 20.0), at(paper, 100.0));
                let verdict = if p100.is_infinite() {
                    "plateau not seen: exact on the grid, the paper's plateau is its arithmetic's"
                        .to_string()
                } else if (p100 - p20).abs() <= 3.0 {
                    format!(
                        "reproduced: constant within {:.1} dB from 20 dB up, at the bias of eq. 18",
                        (p100 - p20).abs()
                    )
                } else {
                    format!("not reproduced: {:+.0} dB from 20 to 100 dB", p100 - p20)
                };
                rows.push([
                    format!("{} {set}, M = {m}", source.name()),
                    "constant above 0 dB".into(),
                    three(paper),
                    three(ml),
                    verdict,
                ]);
            }
        }
    }
    rows
}
