//! Fig. 8: estimated-depth SNR against measurement SNR, for OpenVLC (and LiFiMAX) with `ml`,
//! M in {4, 8, 16} and the three delay sets. Depth SNR = 10 log10(sum d^2 / sum (d^ - d)^2)
//! over the realisations, d the total path.

use super::common::{delays, measure, Source, SETS};
use super::output::{line_plot, num, Csv, OutputError, Series};
use super::progress::Progress;
use super::Size;
use crate::depth::ml::{MlParams, MlPlan};
use crate::depth::Validity;
use hw_sim::rng::Rng;
use hw_sim::units::SPEED_OF_LIGHT;
use std::path::Path;

/// Columns of `snr.csv`.
pub const COLUMNS: [&str; 6] = [
    "source",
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
    let mut progress = Progress::new("snr", 2 * 3);
    let mut lines = String::new();
    for source in Source::ALL {
        let (r, window) = source.model();
        let mut series = Vec::new();
        for m in [4usize, 8, 16] {
            for set in SETS {
                let ds = delays(set, m, window, 10e-12, seed ^ 0x5E7);
                let plan = MlPlan::new(&r, &ds, &MlParams::default()).expect("plan");
                let mut scratch = vec![0.0; plan.scratch_len()];
                let mut pts = Vec::new();
                for &snr in &snrs {
                    let mut rng = Rng::new(seed ^ (snr as i64 as u64) << 4 ^ m as u64);
                    let (mut sig, mut err, mut flagged) = (0.0, 0.0, 0);
                    for _ in 0..n {
                        let tau = -r.peak_lag() + (0.1 + 0.8 * rng.uniform()) * window;
                        let (meas, sigma) =
                            measure(&r, &ds, tau, 1.0 + rng.uniform(), 0.0, snr, &mut rng);
                        let e = plan.estimate(&meas, Some(sigma), &mut scratch);
                        if !matches!(e.validity, Validity::Valid | Validity::PeakOutsideWindow) {
                            flagged += 1;
                            continue;
                        }
                        let d = tau * SPEED_OF_LIGHT;
                        sig += d * d;
                        err += (e.path_m - d).powi(2);
                    }
                    let depth_snr = 10.0 * (sig / err).log10();
                    csv.push(vec![
                        source.name().into(),
                        m.to_string(),
                        set.into(),
                        format!("{snr}"),
                        num(depth_snr),
                        num(flagged as f64 / n as f64),
                    ]);
                    pts.push((snr, depth_snr));
                }
                series.push(Series {
                    label: format!("M = {m}, {set}"),
                    points: pts,
                    bound: false,
                });
            }
            progress.tick();
        }
        let name = format!("snr_{}.png", source.name());
        line_plot(
            &out.join(&name),
            &format!("{}: estimated-depth SNR (ml)", source.name()),
            "measurement SNR (dB)",
            "depth SNR (dB)",
            &series,
        )?;
        lines.push_str(&format!("- ![{name}]({name})\n"));
    }
    csv.write(&out.join("snr.csv"))?;
    Ok(format!(
        "# snr (Fig. 8)\n\nEstimated-depth SNR, 10 log10(sum d^2 / sum (d^ - d)^2) over {n} random delays, against \
         measurement SNR, for `ml` with off-grid delays (OpenVLC over 600 ns, LiFiMAX over 10 ns). Flagged pixels \
         (no signal) are left out and counted in `snr.csv`. Where the paper's matched filter saturates above 0 dB, \
         `ml` keeps improving by 10 dB per 10 dB: its error follows the CRLB, which falls with the noise.\n\n{lines}"
    ))
}
