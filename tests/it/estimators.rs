//! Every estimator against a slow, obviously-correct twin; the paper estimator's own
//! signature; parametric fits; extreme and degenerate cases.

use crate::common;

use common::{lifimax, openvlc};
use pptof::depth::crlb::crlb_tau;
use pptof::depth::frame::{DepthFrame, Estimator, Samples, Scratch, Sigma};
use pptof::depth::matched_filter::PaperPlan;
use pptof::depth::ml::{MlParams, MlPlan};
use pptof::depth::parametric::{fit, Model};
use pptof::depth::reference::ReferenceCurve;
use pptof::depth::{Offset, Validity};
use pptof_base::rng::Rng;
use pptof_base::units::SPEED_OF_LIGHT;

/// Profile cost min over a (> 0) and b of |m - a u(tau) - b|^2, straight from the curve.
fn cost(r: &ReferenceCurve, delays: &[f64], m: &[f64], tau: f64, offset: Offset) -> (f64, f64) {
    let u: Vec<f64> = delays.iter().map(|&s| r.eval(s - tau)).collect();
    let n = u.len() as f64;
    let (mu, mm) = match offset {
        Offset::Free => (u.iter().sum::<f64>() / n, m.iter().sum::<f64>() / n),
        Offset::Zero => (0.0, 0.0),
    };
    let suu: f64 = u.iter().map(|x| (x - mu).powi(2)).sum();
    let sum: f64 = u.iter().zip(m).map(|(x, y)| (x - mu) * (y - mm)).sum();
    let a = sum / suu;
    let j: f64 = u
        .iter()
        .zip(m)
        .map(|(x, y)| (y - mm - a * (x - mu)).powi(2))
        .sum();
    (j, a)
}

/// The slow twin of `ml`: the cost on a 0.2 ps grid over the search range, then golden
/// section around the best point.
fn brute_ml(
    r: &ReferenceCurve,
    delays: &[f64],
    m: &[f64],
    range: (f64, f64),
    offset: Offset,
) -> f64 {
    let step = 0.2e-12;
    let n = ((range.1 - range.0) / step) as usize;
    let mut best = (f64::INFINITY, range.0);
    for k in 0..=n {
        let tau = range.0 + k as f64 * step;
        let (j, a) = cost(r, delays, m, tau, offset);
        if a > 0.0 && j < best.0 {
            best = (j, tau);
        }
    }
    let (mut lo, mut hi) = (best.1 - step, best.1 + step);
    let phi = 0.5 * (5f64.sqrt() - 1.0);
    for _ in 0..60 {
        let x1 = hi - phi * (hi - lo);
        let x2 = lo + phi * (hi - lo);
        if cost(r, delays, m, x1, offset).0 < cost(r, delays, m, x2, offset).0 {
            hi = x2;
        } else {
            lo = x1;
        }
    }
    0.5 * (lo + hi)
}

#[test]
fn ml_matches_its_brute_force_twin_on_random_inputs() {
    for (name, r, window) in [
        ("openvlc", openvlc(), 600e-9),
        ("lifimax", lifimax(), 10e-9),
    ] {
        for offset in [Offset::Free, Offset::Zero] {
            let delays: Vec<f64> = (0..8)
                .map(|i| (i as f64 * window / 7.0 / 10e-12).round() * 10e-12)
                .collect();
            let plan = MlPlan::new(
                &r,
                &delays,
                &MlParams {
                    offset,
                    ..MlParams::default()
                },
            )
            .unwrap();
            let mut scratch = vec![0.0; plan.scratch_len()];
            let mut rng = Rng::new(5);
            for _ in 0..6 {
                let tau = -r.peak_lag() + (0.2 + 0.6 * rng.uniform()) * window;
                let a = 0.5 + rng.uniform();
                let b = if offset == Offset::Free {
                    rng.uniform() - 0.5
                } else {
                    0.0
                };
                let m: Vec<f64> = delays
                    .iter()
                    .map(|&s| a * r.eval(s - tau) + b + 0.01 * rng.normal())
                    .collect();
                // The noise level is known here (0.01); with it estimated from a five-degree
                // residual, detection at 1e-6 would need g above 34 sigma_hat.
                let est = plan.estimate(&m, Some(0.01), &mut scratch);
                assert_eq!(est.validity, Validity::Valid, "{name}");
                let slow = brute_ml(&r, &delays, &m, plan.search_range(), offset);
                let fast = est.path_m / SPEED_OF_LIGHT;
                // The twin's own resolution is about 1e-15 s after golden section; the bound
                // here is a thousandth of the CRLB of this noise level.
                let bound = crlb_tau(&r, &delays, tau, a, 0.01, offset).unwrap();
                assert!(
                    (fast - slow).abs() < 1e-3 * bound + 2e-15,
                    "{name} {offset:?}: {fast:e} vs {slow:e} (CRLB {bound:e})"
                );
                let (j_fast, _) = cost(&r, &delays, &m, fast, offset);
                let (j_slow, _) = cost(&r, &delays, &m, slow, offset);
                assert!(j_fast <= j_slow * (1.0 + 1e-9) + 1e-18);
            }
        }
    }
}

/// A reference sampled on the delayer's 10 ps grid.
fn gridded(r: &ReferenceCurve, half: f64) -> ReferenceCurve {
    let n = (2.0 * half / 10e-12).round() as usize + 1;
    ReferenceCurve::from_fn(-half, half, n, |x| r.eval(x)).unwrap()
}

#[test]
fn paper_estimator_matches_its_twin_and_shows_its_signature() {
    // The paper's own setting (section VI-B): a Gaussian correlation pulse of sigma
    // 44.8 ns on a 1 ns grid, 16 delays on the grid spanning the whole pulse, true delays on
    // the grid, no gain or offset, 100 dB SNR.
    let grid = 1e-9;
    let sd = 44.8e-9;
    let fine = ReferenceCurve::from_fn(-800e-9, 800e-9, 16001, |x| (-0.5 * (x / sd).powi(2)).exp())
        .unwrap();
    let r = ReferenceCurve::from_fn(-800e-9, 800e-9, 1601, |x| fine.eval(x)).unwrap();
    let delays: Vec<f64> = (0..16).map(|i| i as f64 * 24.0 * grid).collect();
    let plan = PaperPlan::new(&r, &delays, Offset::Free).unwrap();
    let mut rng = Rng::new(8);
    let mut on_grid_max: f64 = 0.0;
    let mut off_grid_max: f64 = 0.0;
    let mut off_grid_min = f64::INFINITY;
    for _ in 0..50 {
        let tau = (150.0 + 60.0 * rng.uniform()).round() * grid;
        let clean: Vec<f64> = delays.iter().map(|&s| r.eval(s - tau)).collect();
        let p = clean.iter().map(|v| v * v).sum::<f64>() / 16.0;
        let sigma = (p / 1e10).sqrt();
        let m: Vec<f64> = clean.iter().map(|v| v + sigma * rng.normal()).collect();
        let est = plan.estimate(&m, Some(sigma));
        // The twin: every candidate, the inner product with the curve at the knots.
        let twin = plan
            .candidates()
            .iter()
            .map(|&t| {
                (
                    t,
                    delays
                        .iter()
                        .zip(&m)
                        .map(|(&s, y)| y * r.eval(s - t))
                        .sum::<f64>(),
                )
            })
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap()
            .0;
        assert!((est.path_m / SPEED_OF_LIGHT - twin).abs() < 1e-20);
        on_grid_max = on_grid_max.max((est.path_m / SPEED_OF_LIGHT - tau).abs());
        // Off the grid by 0.3 ns: the estimate stays on the grid, so the grid error shows.
        let tau_off = tau + 0.3e-9;
        let m: Vec<f64> = delays.iter().map(|&s| fine.eval(s - tau_off)).collect();
        let err = (plan.estimate(&m, None).path_m / SPEED_OF_LIGHT - tau_off).abs();
        off_grid_max = off_grid_max.max(err);
        off_grid_min = off_grid_min.min(err);
    }
    println!("paper estimator: on-grid max error {on_grid_max:e} s; off-grid errors {off_grid_min:e}..{off_grid_max:e} s");
    // Exact to machine precision on the grid (with the samples spanning the whole pulse,
    // |Y_Test| does not vary with the candidate, so the raw inner product is unbiased)...
    assert!(on_grid_max < 1e-21, "{on_grid_max:e} s");
    // ...and off the grid the error is the distance to a grid point, 0.3 or 0.7 ns.
    assert!(
        off_grid_min > 0.29e-9 && off_grid_max < 0.71e-9,
        "{off_grid_min:e}..{off_grid_max:e}"
    );
}

#[test]
fn paper_estimator_on_a_fine_grid_shows_the_bias_ml_removes() {
    // On the delayer's 10 ps grid the raw inner product's bias (|Y_Test| varies with the
    // candidate) exceeds the grid step: the paper's estimator is off by far more than the
    // noise, ml is not.
    let fine = lifimax();
    let r = ReferenceCurve::from_fn(-40e-9, 40e-9, 8001, |x| fine.eval(x)).unwrap();
    let delays: Vec<f64> = (0..16).map(|i| i as f64 * 0.6e-9).collect();
    let paper = PaperPlan::new(&r, &delays, Offset::Free).unwrap();
    let ml = MlPlan::new(&r, &delays, &MlParams::default()).unwrap();
    let mut scratch = vec![0.0; ml.scratch_len()];
    let (mut paper_se, mut ml_se) = (0.0, 0.0);
    for k in 0..40 {
        let tau = (200.0 + 13.0 * k as f64) * 10e-12;
        let m: Vec<f64> = delays.iter().map(|&s| r.eval(s - tau)).collect();
        paper_se += (paper.estimate(&m, None).path_m / SPEED_OF_LIGHT - tau).powi(2);
        ml_se += (ml.estimate(&m, None, &mut scratch).path_m / SPEED_OF_LIGHT - tau).powi(2);
    }
    let (paper_rms, ml_rms) = ((paper_se / 40.0).sqrt(), (ml_se / 40.0).sqrt());
    println!("noiseless, 10 ps grid: paper RMS error {paper_rms:e} s, ml {ml_rms:e} s");
    assert!(paper_rms > 20e-12, "{paper_rms:e}");
    assert!(ml_rms < 1e-15, "{ml_rms:e}");
}

#[test]
fn parametric_fits_of_both_curves_reach_r2_0999_and_serve_as_references() {
    // Over the lags a 40 ns (OpenVLC) or 10 ns (LiFiMAX) sweep meets: peak +- (span + lobe/2).
    for (name, r, span, models) in [
        (
            "openvlc",
            openvlc(),
            40e-9,
            vec![Model::Gaussian, Model::Sines],
        ),
        (
            "lifimax",
            lifimax(),
            10e-9,
            vec![Model::Sines, Model::Fourier],
        ),
    ] {
        let reach = span + 0.5 * r.main_lobe_width();
        for model in models {
            let f = fit(model, &r, r.peak_lag() - reach, r.peak_lag() + reach).unwrap();
            println!("{name} {}: R^2 = {:.6}", model.name(), f.r_squared);
            assert!(
                f.r_squared >= 0.999,
                "{name} {}: R^2 {}",
                model.name(),
                f.r_squared
            );
            // Depth with the fitted model as the reference, measurements from the true curve
            // (Fig. 10): the model mismatch leaves a small bias, no failures.
            let delays: Vec<f64> = (0..4).map(|i| i as f64 * span / 3.0).collect();
            let model_curve = f.reference(4096).unwrap();
            let plan = MlPlan::new(&model_curve, &delays, &MlParams::default()).unwrap();
            let mut scratch = vec![0.0; plan.scratch_len()];
            let mut errs = Vec::new();
            for k in 0..50 {
                let tau = -r.peak_lag() + (0.2 + 0.6 * k as f64 / 49.0) * span;
                let m: Vec<f64> = delays.iter().map(|&s| r.eval(s - tau)).collect();
                // Noiseless samples: a nominal sigma of 1e-3 (a residual of one degree of
                // freedom, the model's mismatch alone, cannot pass detection at 1e-6).
                let est = plan.estimate(&m, Some(1e-3), &mut scratch);
                assert!(
                    matches!(est.validity, Validity::Valid | Validity::PeakOutsideWindow),
                    "{:?}",
                    est.validity
                );
                errs.push(est.path_m - tau * SPEED_OF_LIGHT);
            }
            let bias = errs.iter().sum::<f64>() / 50.0;
            let spread = (errs.iter().map(|e| (e - bias).powi(2)).sum::<f64>() / 50.0).sqrt();
            println!(
                "{name} {} as reference, M = 4 noiseless: bias {bias:.4} m, spread {spread:.4} m",
                model.name()
            );
            // The paper: "successful depth reconstruction up to constant". The constant is
            // what calibration's d_o absorbs; what remains must be small against the window.
            assert!(spread < 0.05 * span * SPEED_OF_LIGHT, "{spread}");
        }
    }
}

fn frame_of(est: &Estimator, pixels: Vec<Vec<f64>>, saturated: Option<Vec<bool>>) -> DepthFrame {
    let m = est.delays();
    let n = pixels.len();
    let mut sweep = vec![0.0; m * n];
    for (p, px) in pixels.iter().enumerate() {
        for i in 0..m {
            sweep[i * n + p] = px[i];
        }
    }
    let mut out = DepthFrame::new(n, 1);
    let mut scratch = vec![Scratch::new(est), Scratch::new(est)];
    est.estimate_frame(
        Samples::F64(&sweep),
        saturated.as_deref(),
        Sigma::Residual,
        &mut scratch,
        &mut out,
    );
    out
}

#[test]
fn extreme_cases_are_flagged_not_garbage() {
    let r = lifimax();
    let delays: Vec<f64> = (0..16).map(|i| i as f64 * 10e-9 / 15.0).collect();
    // The paper's estimator carries the bias of its raw inner product (about 0.1-0.2 ns on
    // this fine grid, see above); ml is exact on noiseless samples.
    for (est, exact) in [
        (
            Estimator::Ml(MlPlan::new(&r, &delays, &MlParams::default()).unwrap()),
            1e-12,
        ),
        (
            Estimator::Paper(PaperPlan::new(&gridded(&r, 60e-9), &delays, Offset::Free).unwrap()),
            0.5e-9,
        ),
    ] {
        let mut rng = Rng::new(3);
        let tau = -r.peak_lag() + 5e-9;
        let clean: Vec<f64> = delays
            .iter()
            .map(|&s| 100.0 * r.eval(s - tau) + 10.0)
            .collect();
        let p = clean.iter().map(|v| v * v).sum::<f64>() / 16.0;
        let noisy = |snr_db: f64, rng: &mut Rng| -> Vec<f64> {
            let s = (p / 10f64.powf(snr_db / 10.0)).sqrt();
            clean.iter().map(|v| v + s * rng.normal()).collect()
        };
        let mut nan = clean.clone();
        nan[3] = f64::NAN;
        let mut inf = clean.clone();
        inf[0] = f64::INFINITY;
        // Peak at the window's edge, and a third of a lobe before it (the samples see the
        // falling flank only).
        let edge: Vec<f64> = delays
            .iter()
            .map(|&s| 100.0 * r.eval(s - (-r.peak_lag())))
            .collect();
        let before = -r.peak_lag() - r.main_lobe_width() / 3.0;
        let outside: Vec<f64> = delays.iter().map(|&s| 100.0 * r.eval(s - before)).collect();
        let mut pixels = vec![
            clean.clone(),
            vec![0.0; 16],
            vec![5.0; 16],
            nan,
            inf,
            edge,
            outside,
        ];
        for _ in 0..200 {
            pixels.push(noisy(-30.0, &mut rng));
        }
        let n = pixels.len();
        let mut sat = vec![false; n];
        sat[0] = true;
        let out = frame_of(&est, pixels, Some(sat));
        let v = |i: usize| Validity::ALL[out.validity[i] as usize];
        assert_eq!(v(0), Validity::Saturated);
        assert_eq!(v(1), Validity::NoSignal, "dark pixel");
        assert_eq!(v(2), Validity::NoSignal, "flat pixel");
        assert_eq!(v(3), Validity::NanInput);
        assert_eq!(v(4), Validity::NanInput);
        assert!(
            matches!(v(5), Validity::Valid | Validity::PeakOutsideWindow),
            "edge: {:?}",
            v(5)
        );
        if v(5) == Validity::Valid {
            let err = out.path_m[5] / SPEED_OF_LIGHT + r.peak_lag();
            assert!(err.abs() < exact, "edge: error {err:e} s");
        }
        assert_eq!(v(6), Validity::PeakOutsideWindow, "outside");
        // At -30 dB every pixel is flagged, or valid with a bound that covers its error.
        for i in 7..n {
            assert!(out.amplitude[i].is_finite() && out.offset[i].is_finite());
            if v(i) == Validity::Valid {
                let err = (out.path_m[i] - tau * SPEED_OF_LIGHT).abs();
                assert!(
                    err <= 3.0 * out.crlb_m[i],
                    "-30 dB pixel {i}: error {err} vs CRLB {}",
                    out.crlb_m[i]
                );
            } else {
                assert!(out.path_m[i].is_nan() && out.crlb_m[i].is_nan());
            }
        }
        // Nothing infinite anywhere; NaN only where invalid.
        for i in 0..n {
            assert!(!out.path_m[i].is_infinite() && !out.crlb_m[i].is_infinite());
            assert_eq!(out.path_m[i].is_nan(), v(i) != Validity::Valid);
        }
    }
}
