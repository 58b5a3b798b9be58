//! Figs 6-7: path RMSE (dB) against measurement SNR for M in {4, 8, 16}, three delay sets and
//! both sources: the paper's estimator in its own setting (a Gaussian pulse on its sample
//! grid, on-grid delays) and `ml` in the honest one (the forward model's curves, off-grid
//! delays), box plots over realisations with the CRLB.

use super::common::{db, delays, measure, Source, SETS};
use super::output::{box_plot, num, paper_table, quartiles, Csv, OutputError, Scale, Series};
use super::progress::Progress;
use super::Size;
use crate::depth::crlb::crlb_path;
use crate::depth::matched_filter::PaperPlan;
use crate::depth::ml::{MlParams, MlPlan};
use crate::depth::{Offset, Validity};
use pptof_base::rng::Rng;
use pptof_base::units::SPEED_OF_LIGHT;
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

/// Length: one study's steps in order (the Monte Carlo cells, the table, the plot), as the
/// paper's figure reads.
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
    // (source, estimator, m, set) -> (SNR dB, RMSE m, CRLB m) per SNR, for the table.
    let mut cells: Vec<(Cell, Vec<Point>)> = Vec::new();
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
                    let mut cell = Vec::new();
                    for &snr in &snrs {
                        let mut rng = Rng::new(
                            seed ^ (snr as i64 as u64).wrapping_mul(31)
                                ^ (m as u64) << 8
                                ^ (si as u64) << 16,
                        );
                        // Each realisation's RMSE, in dB (the table) and in mm (the plot).
                        let (mut per_real, mut per_real_mm) = (Vec::new(), Vec::new());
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
                                let r = (se / count as f64).sqrt();
                                per_real.push(db(r));
                                per_real_mm.push(r * 1e3);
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
                        pts.push((snr, quartiles(&per_real_mm)));
                        cell.push((snr, if total > flagged { rmse } else { f64::NAN }, crlb));
                        bound.push((snr, crlb * 1e3));
                    }
                    cells.push(((source, estimator, m, set), cell));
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
                    ("measurement SNR (dB)", "path RMSE (mm, log scale)"),
                    (&boxes, &bound_lines[..1]),
                    Scale::Log10,
                )?;
                summary.push_str(&format!("- ![{name}]({name})\n"));
            }
        }
    }
    csv.write(&out.join("rmse.csv"))?;
    let table = paper_table(&table_rows(&cells));
    Ok(format!(
        "# rmse (Figs 6-7)\n\nPath RMSE in dB (10 log10 of metres, as the paper) against measurement SNR \
         (mean s^2 / sigma^2), {realisations} realisations of {scenarios} random delays per cell. `paper`: eqs. 16-19 \
         in the paper's own setting (a Gaussian pulse, sigma 44.8 ns for OpenVLC and 10 ns for LiFiMAX, on its \
         sample grid, with on-grid delays spanning +-4 sigma); `ml`: the forward model's curves with off-grid \
         delays (OpenVLC over 600 ns, LiFiMAX over 10 ns). The plots draw the RMSE in mm on a log axis: an exact result (0 m, -300 dB in the table) has no place on it, so a box is drawn only where its quartiles are above zero and its whisker then starts at the first quartile; where no realisation is valid (the lowest SNRs) the \
         bound is over all of them. Table: \
         `rmse.csv`; boxes are the quartiles and extremes over realisations, the line the CRLB (first set).\n\n\
         ## Against the paper\n\nThe paper's floors are those of on-grid truth: with the true delay on the \
         reference's sample grid, the paper's estimator finds it exactly where its inner product is unbiased, and \
         its RMSE is then its arithmetic's (the paper's -90 dB is 1 nm). Off the grid no estimator has a floor: the \
         error follows the CRLB down. Paper's setting: the worst RMSE from 50 dB up; realistic: `ml` at 50 dB, with \
         its CRLB.\n\n{table}\n{summary}"
    ))
}

/// A cell of the study: source, estimator, M and delay set.
type Cell = (Source, &'static str, usize, &'static str);
/// A cell's result at one SNR: (SNR dB, RMSE m, CRLB m).
type Point = (f64, f64, f64);

/// The paper's floor for a cell, dB (10 log10 m), where it gives one: LiFiMAX's Fig. 7
/// (-90 uniform, -95 random, about -80 sparse); OpenVLC's Fig. 6 says "negligible" only.
fn paper_floor_db(source: Source, set: &str) -> Option<f64> {
    match (source, set) {
        (Source::LiFiMax, "uniform") => Some(-90.0),
        (Source::LiFiMax, "random") => Some(-95.0),
        (Source::LiFiMax, _) => Some(-80.0),
        _ => None,
    }
}

/// An RMSE for the table: dB, exact, or none.
fn show(m: f64) -> String {
    if m == 0.0 {
        "0 m (exact)".to_string()
    } else if m.is_finite() {
        format!("{:.1} dB", db(m))
    } else {
        "none valid".to_string()
    }
}

/// The table's rows: one per source, set and M.
fn table_rows(cells: &[(Cell, Vec<Point>)]) -> Vec<[String; 5]> {
    let find = |key: Cell| {
        cells
            .iter()
            .find(|(k, _)| *k == key)
            .map_or(&[][..], |(_, v)| v.as_slice())
    };
    let mut rows = Vec::new();
    for source in Source::ALL {
        for set in SETS {
            for m in [4usize, 8, 16] {
                // The paper's setting: its worst RMSE from 50 dB up (its plateau); NaN if
                // any of those SNRs had no valid estimate.
                let plateau: Vec<f64> = find((source, "paper", m, set))
                    .iter()
                    .filter(|c| c.0 >= 50.0)
                    .map(|c| c.1)
                    .collect();
                let floor = if plateau.iter().any(|v| v.is_nan()) {
                    f64::NAN
                } else {
                    plateau.iter().copied().fold(0.0, f64::max)
                };
                let at50 = find((source, "ml", m, set))
                    .iter()
                    .find(|c| c.0 == 50.0)
                    .copied();
                let realistic = at50.map_or("-".into(), |c| {
                    format!("{} (CRLB {})", show(c.1), show(c.2))
                });
                let expected = paper_floor_db(source, set);
                let verdict = match expected {
                    _ if floor.is_nan() => "not reproduced: estimates flagged".to_string(),
                    _ if floor == 0.0 => "reproduced: exact, at or below any floor".to_string(),
                    Some(p) if (db(floor) - p).abs() <= 5.0 => "reproduced within 5 dB".to_string(),
                    None if db(floor) <= -60.0 => "reproduced: negligible (below 1 um)".to_string(),
                    _ => format!(
                        "not reproduced: the raw inner product (eq. 18) is biased by {floor:.2e} m"
                    ),
                };
                rows.push([
                    format!("{} {set}, M = {m}", source.name()),
                    expected.map_or("negligible above 0 dB".into(), |p| format!("{p} dB")),
                    show(floor),
                    realistic,
                    verdict,
                ]);
            }
        }
    }
    rows
}
