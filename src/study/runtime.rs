//! Error against run time: seconds per 640x240 frame against path RMSE / CRLB for every
//! estimator and M, as a table and a Pareto plot. (The criterion benchmark `--bench depth`
//! gives the careful medians; this study repeats the measurement in one run.)

use super::common::{measure, Source};
use super::output::{line_plot_on, num, Csv, OutputError, Scale, Series};
use super::progress::Progress;
use super::Size;
use crate::depth::crlb::crlb_path;
use crate::depth::frame::{DepthFrame, Estimator, Samples, Scratch, Sigma};
use crate::depth::matched_filter::PaperPlan;
use crate::depth::ml::{MlParams, MlPlan};
use crate::depth::parametric::{fit, Model};
use crate::depth::{Offset, Validity};
use pptof_base::rng::Rng;
use pptof_base::units::SPEED_OF_LIGHT;
use std::path::Path;

/// Columns of `runtime.csv`.
pub const COLUMNS: [&str; 7] = [
    "estimator",
    "m",
    "seconds_per_frame",
    "mpixel_per_s",
    "rmse_over_crlb",
    "valid_fraction",
    "pixels",
];

pub fn run(out: &Path, size: Size, seed: u64) -> Result<String, OutputError> {
    let (w, h) = if size == Size::Tiny {
        (64, 24)
    } else {
        (640, 240)
    };
    let n = w * h;
    let (r, window) = Source::LiFiMax.model();
    let threads = std::thread::available_parallelism().map_or(1, |t| t.get());
    let mut csv = Csv::new(&COLUMNS);
    let mut progress = Progress::new("runtime", 10);
    let mut series: Vec<Series> = Vec::new();
    for m in [4usize, 16] {
        let delays: Vec<f64> = (0..m).map(|i| i as f64 * window / (m - 1) as f64).collect();
        let mut rng = Rng::new(seed);
        let mut sweep = vec![0.0f32; m * n];
        let mut truth = vec![0.0; n];
        let mut bound = vec![0.0; n];
        // Each pixel's noise, given to the estimators as the daemon gives its noise model's
        // (from its own residual, M = 4 leaves one degree of freedom and no usable bound).
        let mut sigmas = vec![0.0; n];
        for p in 0..n {
            let tau = -r.peak_lag() + (0.1 + 0.8 * rng.uniform()) * window;
            let a = 500.0 * (1.0 + rng.uniform());
            let (meas, sigma) = measure(&r, &delays, tau, a, 20.0, 40.0, &mut rng);
            for i in 0..m {
                sweep[i * n + p] = meas[i] as f32;
            }
            truth[p] = tau * SPEED_OF_LIGHT;
            sigmas[p] = sigma;
            bound[p] = crlb_path(&r, &delays, tau, a, sigma, Offset::Free).unwrap_or(f64::NAN);
        }
        let mut estimators = vec![
            (
                "ml",
                Estimator::Ml(MlPlan::new(&r, &delays, &MlParams::default()).expect("plan")),
            ),
            (
                "paper",
                Estimator::Paper(PaperPlan::new(&r, &delays, Offset::Free).expect("plan")),
            ),
        ];
        let reach = window + 0.5 * r.main_lobe_width();
        for (name, model) in [
            ("gaussian", Model::Gaussian),
            ("sines", Model::Sines),
            ("fourier", Model::Fourier),
        ] {
            if let Some(f) = fit(model, &r, r.peak_lag() - reach, r.peak_lag() + reach) {
                if let Ok(c) = f.reference(4096) {
                    estimators.push((
                        name,
                        Estimator::Ml(
                            MlPlan::new(&c, &delays, &MlParams::default()).expect("plan"),
                        ),
                    ));
                }
            }
        }
        let mut pts = Vec::new();
        for (name, est) in &estimators {
            let mut scratch: Vec<Scratch> = (0..threads).map(|_| Scratch::new(est)).collect();
            let mut frame = DepthFrame::new(w, h);
            let mut times = Vec::new();
            for _ in 0..3 {
                let t = std::time::Instant::now();
                est.estimate_frame(
                    Samples::F32(&sweep),
                    None,
                    Sigma::PerPixel(&sigmas),
                    &mut scratch,
                    &mut frame,
                );
                times.push(t.elapsed().as_secs_f64());
            }
            times.sort_by(f64::total_cmp);
            let secs = times[1];
            let (mut se, mut cb, mut valid) = (0.0, 0.0, 0);
            for p in 0..n {
                if frame.validity[p] == Validity::Valid as u8 {
                    valid += 1;
                    se += (frame.path_m[p] - truth[p]).powi(2);
                    cb += bound[p].powi(2);
                }
            }
            let ratio = (se / cb).sqrt();
            csv.push(vec![
                name.to_string(),
                m.to_string(),
                num(secs),
                num(n as f64 / secs / 1e6),
                num(ratio),
                num(valid as f64 / n as f64),
                n.to_string(),
            ]);
            pts.push((secs * 1e3, ratio, *name));
            progress.tick();
        }
        for (x, y, name) in &pts {
            series.push(Series {
                label: format!("{name}, M = {m}"),
                points: vec![(*x, *y)],
                bound: false,
            });
        }
    }
    line_plot_on(
        &out.join("runtime.png"),
        "error against run time (640x240, LiFiMAX, 40 dB)",
        (
            "milliseconds per frame (median of 3, all cores), log scale",
            "path RMSE / CRLB, log scale",
        ),
        &series,
        (Scale::Log10, Scale::Log10),
    )?;
    csv.write(&out.join("runtime.csv"))?;
    Ok(format!(
        "# runtime: error against run time\n\n{w}x{h} synthetic LiFiMAX frames (uniform delays over 10 ns, random \
         delay and gain per pixel, 40 dB SNR), every estimator at M = 4 and 16 on {threads} threads; seconds are the \
         median of 3 runs with each pixel's noise sigma given (as the daemon gives its noise model's), the error is path RMSE over the CRLB at the truth, over the valid pixels. Both axes are logarithmic; a point is drawn a pixel larger than the next series' so that \
         points on one spot all show. Table: `runtime.csv`.\n\n\
         - ![runtime.png](runtime.png)\n"
    ))
}
