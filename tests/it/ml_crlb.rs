//! The `ml` estimator sits at the Cramér–Rao bound: Monte Carlo over noise realisations,
//! off-grid delays, M in {4, 8, 16}, uniform / random / sparse-ruler sets, SNR 20-100 dB,
//! for both sources' correlation curves.

use pptof::depth::crlb::crlb_tau;
use pptof::depth::delay_set::{delay_set, Scheme};
use pptof::depth::ml::{MlParams, MlPlan};
use pptof::depth::reference::ReferenceCurve;
use pptof::depth::{Offset, Validity};
use pptof_base::rng::Rng;
use pptof_base::units::SPEED_OF_LIGHT;

use crate::common;
use common::{lifimax, openvlc};

struct Stats {
    rmse_over_crlb: f64,
    /// RMS of the CRLB over the realisations, metres.
    crlb_m: f64,
    invalid: usize,
}

/// RMSE of the path over `n` realisations, divided by the RMS CRLB at the true delays.
fn run(reference: &ReferenceCurve, delays: &[f64], snr_db: f64, n: usize, seed: u64) -> Stats {
    let plan = MlPlan::new(reference, delays, &MlParams::default()).unwrap();
    let mut rng = Rng::new(seed);
    let smin = delays.iter().copied().fold(f64::INFINITY, f64::min);
    let smax = delays.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let peak = reference.peak_lag();
    let (mut se, mut bound, mut invalid) = (0.0, 0.0, 0);
    let mut scratch = vec![0.0; plan.scratch_len()];
    for _ in 0..n {
        // An off-grid delay whose peak lies in the middle 80 % of the swept window.
        let tau = smin - peak + (0.1 + 0.8 * rng.uniform()) * (smax - smin);
        let (a, b) = (1.0 + rng.uniform(), 0.0);
        let clean: Vec<f64> = delays
            .iter()
            .map(|&s| a * reference.eval(s - tau) + b)
            .collect();
        let power = clean.iter().map(|v| v * v).sum::<f64>() / clean.len() as f64;
        let sigma = (power / 10f64.powf(snr_db / 10.0)).sqrt();
        let m: Vec<f64> = clean.iter().map(|v| v + sigma * rng.normal()).collect();
        let est = plan.estimate(&m, Some(sigma), &mut scratch);
        // A peak pushed just past the window by the noise is flagged but keeps its
        // estimate: it counts in the RMSE. Every other flag is a failure here.
        if !matches!(est.validity, Validity::Valid | Validity::PeakOutsideWindow) {
            invalid += 1;
            continue;
        }
        se += (est.path_m - tau * SPEED_OF_LIGHT).powi(2);
        let c = crlb_tau(reference, delays, tau, a, sigma, Offset::Free).unwrap() * SPEED_OF_LIGHT;
        bound += c * c;
    }
    let valid = (n - invalid).max(1) as f64;
    Stats {
        rmse_over_crlb: (se / bound).sqrt(),
        crlb_m: (bound / valid).sqrt(),
        invalid,
    }
}

fn sets(m: usize, start: f64, width: f64) -> Vec<(&'static str, Vec<f64>)> {
    [
        ("uniform", Scheme::Uniform),
        ("random", Scheme::Random { seed: 5 }),
        ("sparse ruler", Scheme::SparseRuler),
    ]
    .into_iter()
    .map(|(name, s)| {
        let d = delay_set(&s, m, start, width, 1e-6).unwrap();
        (name, d.iter().map(|d| d.seconds()).collect())
    })
    .collect()
}

/// Each source with a window its main lobe fills: OpenVLC's lobe (FWHM 369 ns) needs
/// 400 ns, LiFiMAX's (6.7 ns) 10 ns.
fn cases() -> Vec<(&'static str, ReferenceCurve, f64)> {
    vec![
        ("openvlc", openvlc(), 600e-9),
        ("lifimax", lifimax(), 10e-9),
    ]
}

#[test]
fn ml_rmse_is_within_ten_percent_of_the_crlb_from_20_to_100_db() {
    let mut worst: f64 = 0.0;
    for (name, reference, window) in cases() {
        for m in [4, 8, 16] {
            for (set, delays) in sets(m, 0.0, window) {
                for snr in [20.0, 40.0, 60.0, 80.0, 100.0] {
                    let s = run(&reference, &delays, snr, 1000, 17 + m as u64 + snr as u64);
                    println!(
                        "{name} M={m:2} {set:12} {snr:5.0} dB: RMSE/CRLB {:.3} invalid {}",
                        s.rmse_over_crlb, s.invalid
                    );
                    assert_eq!(s.invalid, 0, "{name} M={m} {set} {snr} dB");
                    assert!(
                        s.rmse_over_crlb <= 1.10,
                        "{name} M={m} {set} {snr} dB: {:.3}",
                        s.rmse_over_crlb
                    );
                    worst = worst.max(s.rmse_over_crlb);
                }
            }
        }
    }
    println!("worst RMSE/CRLB {worst:.3}");
}

/// The highest SNR (dB, on a 2 dB grid scanning down from `top`) where the estimator
/// breaks down: its RMSE exceeds twice the CRLB, more than 5 % of pixels are flagged, or
/// the bound itself exceeds the spread of a guess uniform over the window (it no longer
/// describes an estimate). -30 if none happens above -30 dB.
fn breakdown(reference: &ReferenceCurve, delays: &[f64], top: f64) -> f64 {
    let smin = delays.iter().copied().fold(f64::INFINITY, f64::min);
    let smax = delays.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let uninformative = (smax - smin) * SPEED_OF_LIGHT / 12f64.sqrt();
    let mut snr = top;
    while snr > -30.0 {
        let s = run(reference, delays, snr, 300, 99);
        if s.rmse_over_crlb > 2.0 || s.invalid > 15 || s.crlb_m > uninformative {
            return snr;
        }
        snr -= 2.0;
    }
    -30.0
}

#[test]
fn breakdown_snr_per_source_m_and_delay_set() {
    // The paper claims the matched filter succeeds above 0 dB. With a window its main lobe
    // fills, ml breaks down below 20 dB everywhere (the test above holds from 20 dB up); in
    // the delayer's 50 ns window OpenVLC's 369 ns lobe shows only its top, and the break
    // comes far higher: the physics of a 1 MHz code seen through a 50 ns window.
    println!("source   window   M  set           breakdown SNR (dB)");
    for (name, reference, window) in cases() {
        for m in [4, 8, 16] {
            for (set, delays) in sets(m, 0.0, window) {
                let b = breakdown(&reference, &delays, 30.0);
                println!("{name:8} {:5.0} ns {m:2} {set:13} {b:5.0}", window * 1e9);
                assert!(b < 20.0, "{name} M={m} {set}: breakdown at {b} dB");
            }
        }
    }
    let reference = openvlc();
    for m in [4, 8, 16] {
        for (set, delays) in sets(m, 0.0, 50e-9) {
            let b = breakdown(&reference, &delays, 80.0);
            println!("openvlc     50 ns {m:2} {set:13} {b:5.0}");
            // Above the breakdown it is efficient again.
            let s = run(&reference, &delays, b + 12.0, 1000, 3);
            assert!(
                s.rmse_over_crlb <= 1.10,
                "M={m} {set} at {} dB: {}",
                b + 12.0,
                s.rmse_over_crlb
            );
        }
    }
}

/// With the noise unknown, the bound each pixel reports uses the noise estimated from its
/// fit's residual; through the frame path (four pixels per call) it must match the true
/// bound at every SNR, 100 dB included, where |m~|^2 - g^2 would be rounding noise.
#[test]
fn reported_bound_with_unknown_noise_matches_the_true_bound_up_to_100_db() {
    use pptof::depth::frame::{DepthFrame, Estimator, Samples, Scratch, Sigma};
    let reference = lifimax();
    let delays: Vec<f64> = delay_set(&Scheme::Uniform, 16, 0.0, 10e-9, 1e-6)
        .unwrap()
        .iter()
        .map(|d| d.seconds())
        .collect();
    let est = Estimator::Ml(MlPlan::new(&reference, &delays, &MlParams::default()).unwrap());
    let (w, h) = (64, 32);
    let n = w * h;
    for snr_db in [20.0, 60.0, 100.0] {
        let mut rng = Rng::new(3 + snr_db as u64);
        let mut sweep = vec![0.0f64; 16 * n];
        let (mut truth, mut bound) = (vec![0.0; n], vec![0.0; n]);
        for p in 0..n {
            let tau = -reference.peak_lag() + (0.1 + 0.8 * rng.uniform()) * 10e-9;
            let a = 100.0 * (1.0 + rng.uniform());
            let clean: Vec<f64> = delays
                .iter()
                .map(|&s| a * reference.eval(s - tau) + 20.0)
                .collect();
            let power = clean.iter().map(|v| v * v).sum::<f64>() / 16.0;
            let sigma = (power / 10f64.powf(snr_db / 10.0)).sqrt();
            for (i, c) in clean.iter().enumerate() {
                sweep[i * n + p] = c + sigma * rng.normal();
            }
            truth[p] = tau * SPEED_OF_LIGHT;
            bound[p] = crlb_tau(&reference, &delays, tau, a, sigma, Offset::Free).unwrap()
                * SPEED_OF_LIGHT;
        }
        let mut out = DepthFrame::new(w, h);
        let mut scratch = vec![Scratch::new(&est)];
        est.estimate_frame(
            Samples::F64(&sweep),
            None,
            Sigma::Residual,
            &mut scratch,
            &mut out,
        );
        // Detection with sigma from a 13-degree residual at 1e-6 needs g above about 9
        // sigma_hat (a Student-t's tails): at 20 dB it rejects some pixels, above none.
        let valid: Vec<usize> = (0..n).filter(|&p| out.validity[p] == 0).collect();
        let fraction = valid.len() as f64 / n as f64;
        let least = if snr_db < 30.0 { 0.9 } else { 1.0 };
        assert!(fraction >= least, "{snr_db} dB: valid {fraction}");
        let mut ratio: Vec<f64> = valid.iter().map(|&p| out.crlb_m[p] / bound[p]).collect();
        ratio.sort_by(f64::total_cmp);
        let median = ratio[ratio.len() / 2];
        let se: f64 = valid
            .iter()
            .map(|&p| (out.path_m[p] - truth[p]).powi(2))
            .sum();
        let cb: f64 = valid.iter().map(|&p| bound[p] * bound[p]).sum();
        let rmse_over_crlb = (se / cb).sqrt();
        println!(
            "{snr_db} dB: median reported/true bound {median:.3}, RMSE/CRLB {rmse_over_crlb:.3}"
        );
        // The noise estimate from 13 degrees of freedom is unbiased in variance; its median
        // sits a few per cent low.
        assert!((0.85..=1.1).contains(&median), "{snr_db} dB: {median}");
        assert!(rmse_over_crlb <= 1.1, "{snr_db} dB: {rmse_over_crlb}");
    }
}

/// Valid pixels, their share beyond 3 bounds and their RMS error in bounds, for `plan`'s
/// estimates of `n` pixels drawn with g from `lo` to `hi` noise units (uniform), 16
/// delays over 45 ns, sigma 1 known; and the largest ratio of a valid pixel's bound to
/// the CRLB at its estimated gain (`bare`'s).
fn near_detection(
    plan: &MlPlan,
    bare: &MlPlan,
    (lo, hi): (f64, f64),
    n: usize,
) -> (usize, f64, f64, f64) {
    let reference = lifimax();
    let delays = plan_delays();
    let mut scratch = vec![0.0; plan.scratch_len().max(bare.scratch_len())];
    let mut rng = Rng::new(77);
    let (mut valid, mut beyond, mut s2, mut ratio) = (0usize, 0usize, 0.0f64, 0.0f64);
    for _ in 0..n {
        let tau = -reference.peak_lag() + (0.05 + 0.9 * rng.uniform()) * 45e-9;
        let clean: Vec<f64> = delays.iter().map(|&s| reference.eval(s - tau)).collect();
        let mu = clean.iter().sum::<f64>() / clean.len() as f64;
        let norm = clean.iter().map(|v| (v - mu).powi(2)).sum::<f64>().sqrt();
        let level = lo + (hi - lo) * rng.uniform();
        let meas: Vec<f64> = clean
            .iter()
            .map(|v| level / norm * v + 3.0 + rng.normal())
            .collect();
        let est = plan.estimate(&meas, Some(1.0), &mut scratch);
        let reference_est = bare.estimate(&meas, Some(1.0), &mut scratch);
        assert_eq!(
            est.validity, reference_est.validity,
            "the margin changes no verdict"
        );
        if est.validity != Validity::Valid {
            continue;
        }
        let bound = est.crlb_path_m.unwrap();
        let r = (est.path_m - tau * SPEED_OF_LIGHT) / bound;
        valid += 1;
        beyond += (r.abs() > 3.0) as usize;
        s2 += r * r;
        ratio = ratio.max(bound / reference_est.crlb_path_m.unwrap());
    }
    let v = valid.max(1) as f64;
    (valid, beyond as f64 / v, (s2 / v).sqrt(), ratio)
}

fn plan_delays() -> Vec<f64> {
    delay_set(&Scheme::Uniform, 16, 0.0, 45e-9, 1e-6)
        .unwrap()
        .iter()
        .map(|d| d.seconds())
        .collect()
}

/// Near detection the pixels that pass are those whose noise raised g, so their gain is
/// overestimated and the CRLB at it too small (the threshold effect as a pixel meets
/// it). On pixels from half the detection threshold to 1.5 times it (16 delays over 45
/// ns, the daemon's tests on) the CRLB at the estimated gain leaves more than 0.5 % of
/// valid pixels beyond 3 bounds; the bound at the gain's lower confidence bound
/// (`gain_margin`) holds there, and at six thresholds up it is the CRLB within 4 % (the
/// factor g / (g - 1): measured 0.70 % and 0.36 % beyond, RMS 1.083 and 0.956, at most
/// 1.035 at six thresholds).
#[test]
fn the_bound_near_detection_holds_at_the_gain_s_lower_confidence_bound() {
    let reference = lifimax();
    let delays = plan_delays();
    let base = MlParams {
        fit_false_alarm: Some(1e-4),
        distant_false_alarm: Some(1e-6),
        ..MlParams::default()
    };
    let margin = MlParams {
        gain_margin: pptof::depth::ml::GAIN_MARGIN,
        ..base.clone()
    };
    let bare = MlPlan::new(&reference, &delays, &base).unwrap();
    let plan = MlPlan::new(&reference, &delays, &margin).unwrap();
    let t = plan.detection_thresholds().0;
    let near = (0.5 * t, 1.5 * t);
    let (n0, beyond0, rms0, _) = near_detection(&bare, &bare, near, 200_000);
    let (n1, beyond1, rms1, _) = near_detection(&plan, &bare, near, 200_000);
    let (nb, beyond_b, rms_b, ratio_b) = near_detection(&plan, &bare, (6.0 * t, 10.0 * t), 20_000);
    println!(
        "threshold {t:.2}; near it {n0} valid: CRLB at a^ {beyond0:.4} beyond 3 bounds, RMS \
         {rms0:.3}; at the gain's lower bound {beyond1:.4}, RMS {rms1:.3}; bright {nb} \
         valid: {beyond_b:.4}, RMS {rms_b:.3}, bound at most {ratio_b:.4} of the CRLB at a^"
    );
    assert!(n0 > 3000 && n0 == n1, "{n0} {n1}");
    assert!(
        beyond0 > 0.005 && rms0 > 1.04,
        "the CRLB at a^ fails here: {beyond0} {rms0}"
    );
    assert!(beyond1 <= 0.005 && rms1 <= 1.0, "{beyond1} {rms1}");
    assert!(
        nb > 15_000 && beyond_b <= 0.005 && ratio_b < 1.04,
        "{beyond_b} {ratio_b}"
    );
}
