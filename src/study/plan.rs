//! The sweep planner (scene economy): given the reference, a depth range and a noise level,
//! the smallest delay set whose worst-case CRLB over the range meets a target precision,
//! compared with uniform, random and sparse-ruler sets of the same and larger M.
//!
//! Greedy: start from the two ends of the window, add the grid delay that lowers the
//! worst-case bound most, until the target is met (or M reaches 32).

use super::common::{delays, Source, SETS};
use super::output::{line_plot, num, Csv, OutputError, Series};
use super::Size;
use crate::depth::crlb::crlb_path;
use crate::depth::reference::ReferenceCurve;
use crate::depth::Offset;
use std::path::Path;

/// Columns of `plan.csv`.
pub const COLUMNS: [&str; 5] = ["set", "m", "worst_crlb_m", "meets_target", "delays_ns"];

/// Worst-case path bound over `taus` for `ds`.
fn worst(r: &ReferenceCurve, ds: &[f64], taus: &[f64], a: f64, sigma: f64) -> f64 {
    taus.iter()
        .map(|&t| crlb_path(r, ds, t, a, sigma, Offset::Free).unwrap_or(f64::INFINITY))
        .fold(0.0, f64::max)
}

pub fn run(out: &Path, size: Size, _seed: u64) -> Result<String, OutputError> {
    let (r, window) = Source::LiFiMax.model();
    // The depth range of interest: peaks anywhere in the middle 80 % of the window.
    let taus: Vec<f64> = (0..=20)
        .map(|k| -r.peak_lag() + (0.1 + 0.04 * k as f64) * window)
        .collect();
    let (a, sigma, target) = (1.0, 0.01, 0.020);
    let candidates: Vec<f64> = (0..=(window / 100e-12) as usize)
        .map(|k| k as f64 * 100e-12)
        .collect();
    let max_m = if size == Size::Tiny { 6 } else { 32 };
    let mut chosen = vec![0.0, window];
    let mut planned = Vec::new();
    loop {
        let w = worst(&r, &chosen, &taus, a, sigma);
        planned.push((chosen.len(), w, chosen.clone()));
        if w <= target || chosen.len() >= max_m {
            break;
        }
        let best = candidates
            .iter()
            .filter(|c| !chosen.iter().any(|d| (d - *c).abs() < 1e-15))
            .map(|&c| {
                let mut trial = chosen.clone();
                trial.push(c);
                (worst(&r, &trial, &taus, a, sigma), c)
            })
            .min_by(|x, y| x.0.total_cmp(&y.0));
        match best {
            Some((_, c)) => {
                chosen.push(c);
                chosen.sort_by(f64::total_cmp);
            }
            None => break,
        }
    }
    let mut csv = Csv::new(&COLUMNS);
    let fmt = |ds: &[f64]| {
        ds.iter()
            .map(|d| format!("{:.2}", d * 1e9))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let mut series = vec![Series {
        label: "planned (greedy)".into(),
        points: planned
            .iter()
            .map(|(m, w, _)| (*m as f64, w * 1e3))
            .collect(),
        bound: false,
    }];
    for (m, w, ds) in &planned {
        csv.push(vec![
            "planned".into(),
            m.to_string(),
            num(*w),
            (*w <= target).to_string(),
            fmt(ds),
        ]);
    }
    let final_m = planned.last().map_or(0, |p| p.0);
    for set in SETS {
        let mut pts = Vec::new();
        for m in [4usize, 8, 12, 16, 24, 32]
            .into_iter()
            .filter(|&m| m <= max_m.max(8))
        {
            let ds = delays(set, m, window, 10e-12, 5);
            let w = worst(&r, &ds, &taus, a, sigma);
            csv.push(vec![
                set.into(),
                m.to_string(),
                num(w),
                (w <= target).to_string(),
                fmt(&ds),
            ]);
            pts.push((m as f64, w * 1e3));
        }
        series.push(Series {
            label: set.into(),
            points: pts,
            bound: false,
        });
    }
    series.push(Series {
        label: format!("target {} mm", target * 1e3),
        points: vec![(2.0, target * 1e3), (max_m as f64, target * 1e3)],
        bound: true,
    });
    line_plot(
        &out.join("plan.png"),
        "worst-case path CRLB over the depth range (LiFiMAX, 10 ns)",
        "delays M",
        "worst-case CRLB (mm)",
        &series,
    )?;
    csv.write(&out.join("plan.csv"))?;
    Ok(format!(
        "# plan: the sweep planner\n\nLiFiMAX reference, peaks anywhere in the middle 80 % of a 10 ns window, gain 1, \
         noise sigma {sigma} (40 dB at the peak), target {} mm worst-case path CRLB (the paper's worst case at 25 cm). The greedy planner reaches \
         {:.2} mm with M = {final_m}; `plan.csv` compares uniform, random and sparse-ruler sets of M = 4 to 32. \
         Fewer delays mean shorter sweeps: the scene economy of DESIGN.md.\n\n- ![plan.png](plan.png)\n",
        target * 1e3,
        planned.last().map_or(f64::NAN, |p| p.1 * 1e3)
    ))
}
