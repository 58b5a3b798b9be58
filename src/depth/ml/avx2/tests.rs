//! The lanes against the per-pixel estimator, on pixels of every kind.

use super::*;
use crate::depth::ml::MlParams;
use crate::depth::reference::ReferenceCurve;

/// Pixels of every kind side by side: clean, noisy, low SNR, negative gain, peaks at and
/// beyond the window's ends, dark, NaN and infinite samples.
pub(in crate::depth::ml) fn pixel(
    kind: usize,
    delays: &[f64],
    c: &ReferenceCurve,
    rng: &mut pptof_base::rng::Rng,
) -> Vec<f64> {
    let u = rng.uniform();
    let (tau, a, noise) = match kind % 8 {
        0 => (-2e-9 + 12e-9 * u, 50.0 + 100.0 * rng.uniform(), 0.5),
        1 => (1e-9 + 6e-9 * u, 100.0, 1e-6),
        2 => (-2e-9 + 12e-9 * u, 2.0, 1.0),
        3 => (4e-9, -30.0, 0.5),
        4 => (-6e-9 + 3e-9 * u, 80.0, 0.5),
        5 => (11e-9 + 3e-9 * u, 80.0, 0.5),
        6 => (0.0, 0.0, 0.0),
        _ => (3e-9, 60.0, 0.5),
    };
    let mut x: Vec<f64> = delays
        .iter()
        .map(|&s| a * c.eval(s - tau) + 3.0 + noise * rng.normal())
        .collect();
    if kind % 8 == 6 {
        x.fill(7.0);
    }
    if kind % 8 == 7 {
        let i = (rng.uniform() * x.len() as f64) as usize % x.len();
        x[i] = if rng.uniform() < 0.5 {
            f64::NAN
        } else {
            f64::INFINITY
        };
    }
    x
}

/// The reference of the lanes' tests: a 3 ns lobe with a ripple.
pub(in crate::depth::ml) fn reference() -> ReferenceCurve {
    ReferenceCurve::from_fn(-60e-9, 60e-9, 12001, |x| {
        (-(x / 3e-9).powi(2)).exp() * (1.0 + 0.2 * (x / 2e-9).cos())
    })
    .unwrap()
}

/// A plan per case (M uniform delays over a window, seconds) and offset model:
/// (M, window, offset, delays, plan).
pub(in crate::depth::ml) fn plans(
    c: &ReferenceCurve,
    cases: impl IntoIterator<Item = (usize, f64)>,
) -> Vec<(usize, f64, Offset, Vec<f64>, MlPlan)> {
    let mut out = Vec::new();
    for (m, window) in cases {
        for offset in [Offset::Free, Offset::Zero] {
            if m < offset.unknowns() {
                continue;
            }
            let delays: Vec<f64> = (0..m).map(|i| i as f64 * window / m as f64).collect();
            // The fit test on, so that its decisions are compared too (it fires where
            // a known sigma is below the pixel's real noise); the bound at the gain's
            // lower confidence bound with the free offset (the daemon's), at a^ without.
            let params = MlParams {
                offset,
                fit_false_alarm: Some(1e-3),
                gain_margin: match offset {
                    Offset::Free => crate::depth::ml::GAIN_MARGIN,
                    Offset::Zero => 0.0,
                },
                ..MlParams::default()
            };
            let plan = MlPlan::new(c, &delays, &params).unwrap();
            out.push((m, window, offset, delays, plan));
        }
    }
    out
}

/// Whether result l of `r` is `one` to rounding (NaN where it is NaN).
pub(in crate::depth::ml) fn agrees<const N: usize>(
    r: &PixelResults<N>,
    l: usize,
    one: &PixelEstimate,
) -> bool {
    let (path, amp, off, crlb, code) = one.stored();
    let close =
        |x: f64, y: f64| (x.is_nan() && y.is_nan()) || (x - y).abs() <= 1e-9 * (1.0 + y.abs());
    r.validity[l] == code
        && close(r.path_m[l], path)
        && close(r.amplitude[l], amp)
        && close(r.offset[l], off)
        && close(r.crlb_m[l], crlb)
}

#[test]
fn lanes_agree_with_the_per_pixel_estimator() {
    let c = reference();
    let mut rng = pptof_base::rng::Rng::new(5);
    let (mut fast_lanes, mut mixed) = (0, 0);
    // A 9 ns window (24 coarse candidates) and a 40 ns one (more than 32: the general
    // path of the coarse maximum).
    let cases = [3, 4, 5, 8, 13, 16].map(|m| (m, 9e-9));
    for (m, window, offset, delays, plan) in plans(&c, cases.into_iter().chain([(16, 40e-9)])) {
        assert!(window < 10e-9 || plan.grid_sizes().0 > 32);
        let mut s1 = vec![0.0; plan.scratch_len()];
        let mut s2 = vec![0.0; plan.scratch_len()];
        let mut out = LaneResults::default();
        for round in 0..400 {
            let px: Vec<Vec<f64>> = (0..LANES)
                .map(|l| {
                    let kind = if round % 2 == 0 { 0 } else { round * 7 + l * 3 };
                    pixel(kind, &delays, &c, &mut rng)
                })
                .collect();
            let mut lane_major = vec![0.0; m * LANES];
            for (l, p) in px.iter().enumerate() {
                for i in 0..m {
                    lane_major[i * LANES + l] = p[i];
                }
            }
            // A sigma of each lane's own (the noise model's), or the residual's.
            let per_lane = [0.5, 0.9, 0.25, 2.0];
            let sigma = (round % 3 == 0).then_some(&per_lane[..]);
            plan.estimate_lanes(&lane_major, sigma, &mut s1, &mut out);
            for (l, p) in px.iter().enumerate() {
                let one = plan.estimate_local(p, sigma.map(|s| s[l]), &mut s2);
                assert!(
                    agrees(&out, l, &one),
                    "M = {m}, {offset:?}: lane {l} of {out:?} vs {one:?} from {p:?}"
                );
                fast_lanes += usize::from(one.validity == Validity::Valid);
                mixed += usize::from(one.validity == Validity::Mixed);
            }
        }
    }
    assert!(mixed > 100, "the fit test fired on {mixed} pixels only");
    assert!(
        fast_lanes > 4000,
        "too few valid pixels compared: {fast_lanes}"
    );
}
