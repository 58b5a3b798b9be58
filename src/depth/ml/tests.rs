//! The estimator's pieces against slow references: the AVX2 kernels against the portable
//! ones, the no-signal shortcut, the solve, the fitted start, the closed-form residual and
//! the Hermite maximum.

use super::*;

#[test]
fn the_avx2_kernels_agree_with_the_portable_ones() {
    if !avx2_available() {
        eprintln!("this CPU has no AVX2 + FMA: the portable kernels are the only ones");
        return;
    }
    let c = ReferenceCurve::from_fn(-30e-9, 30e-9, 6001, |x| {
        (-(x / 3e-9).powi(2)).exp() * (1.0 + 0.2 * (x / 2e-9).cos())
    })
    .unwrap();
    let mut rng = pptof_base::rng::Rng::new(11);
    for m in [4, 5, 8, 13, 16] {
        let delays: Vec<f64> = (0..m).map(|i| i as f64 * 9e-9 / m as f64).collect();
        let plan = MlPlan::new(&c, &delays, &MlParams::default()).unwrap();
        let mut s1 = vec![0.0; plan.scratch_len()];
        let mut s2 = vec![0.0; plan.scratch_len()];
        for _ in 0..500 {
            let tau = -2e-9 + 12e-9 * rng.uniform();
            let a = 10.0 + 100.0 * rng.uniform();
            let x: Vec<f64> = delays
                .iter()
                .map(|&s| a * c.eval(s - tau) + 3.0 + 0.5 * rng.normal())
                .collect();
            // SAFETY: checked above that the CPU has AVX2 and FMA.
            let fast = unsafe { plan.estimate_avx2(&x, None, &mut s1) };
            let slow = plan.estimate_portable(&x, None, &mut s2);
            assert_eq!(fast.validity, slow.validity, "M = {m}, tau = {tau:e}");
            if fast.validity.is_valid() {
                assert!(
                    (fast.path_m - slow.path_m).abs() < 1e-9,
                    "M = {m}: {} vs {}",
                    fast.path_m,
                    slow.path_m
                );
            }
        }
    }
}

/// Samples straddling the detection threshold: pure noise, and peaks whose g / sigma
/// runs from 0 to about twice the detection threshold (5-6 sigma at 1e-6).
fn weak_pixel(delays: &[f64], c: &ReferenceCurve, rng: &mut pptof_base::rng::Rng) -> Vec<f64> {
    let tau = -2e-9 + 12e-9 * rng.uniform();
    let a = if rng.uniform() < 0.3 {
        0.0
    } else {
        12.0 * rng.uniform()
    };
    delays
        .iter()
        .map(|&s| a * c.eval(s - tau) + 3.0 + rng.normal())
        .collect()
}

/// The best coarse g (double precision) and |m~|^2 of a pixel, as the estimator sees them.
fn coarse_best(plan: &MlPlan, m: &[f64]) -> (f64, f64, Vec<f64>) {
    let mu = match plan.offset {
        Offset::Free => mean(m),
        Offset::Zero => 0.0,
    };
    let mt: Vec<f64> = m.iter().map(|v| v - mu).collect();
    let g = |j: usize| -> f64 {
        let row = &plan.fine[j * 2 * plan.mp..][..plan.m];
        row.iter().zip(&mt).map(|(a, b)| a * b).sum()
    };
    let gc = plan
        .coarse_index
        .iter()
        .map(|&j| g(j))
        .fold(f64::NEG_INFINITY, f64::max);
    let all: Vec<f64> = (0..plan.n_fine).map(g).collect();
    (gc, mt.iter().map(|v| v * v).sum(), all)
}

#[test]
fn the_no_signal_shortcut_is_sound_and_changes_no_result() {
    let gauss = ReferenceCurve::from_fn(-30e-9, 30e-9, 6001, |x| {
        (-(x / 3e-9).powi(2)).exp() * (1.0 + 0.2 * (x / 2e-9).cos())
    })
    .unwrap();
    let lifi = crate::depth::model_curves::Source::LiFiMax.model().0;
    let mut rng = pptof_base::rng::Rng::new(23);
    let (mut fired, mut pixels) = (0, 0);
    for (name, c) in [("gaussian", &gauss), ("LiFiMAX", &lifi)] {
        for m in [4, 8, 16] {
            for offset in [Offset::Free, Offset::Zero] {
                let delays: Vec<f64> = (0..m).map(|i| i as f64 * 9e-9 / m as f64).collect();
                let params = MlParams {
                    offset,
                    ..MlParams::default()
                };
                let plan = MlPlan::new(c, &delays, &params).unwrap();
                let slack = plan.coarse_slack;
                assert!(slack > 0.0 && slack < 0.2, "{name} M = {m}: slack {slack}");
                // The same plan without the shortcut: every pixel refined.
                let mut full = plan.clone();
                full.coarse_slack = f64::INFINITY;
                let mut s1 = vec![0.0; plan.scratch_len()];
                let mut s2 = vec![0.0; plan.scratch_len()];
                let (mut o1, mut o2) = (LaneResults::default(), LaneResults::default());
                for round in 0..300 {
                    let sigma = (round % 2 == 0).then_some(1.0);
                    let px: Vec<Vec<f64>> = (0..LANES)
                        .map(|_| weak_pixel(&delays, c, &mut rng))
                        .collect();
                    for p in &px {
                        // The bound: g nowhere above the coarse best by more than the slack.
                        let (gc, energy, all) = coarse_best(&plan, p);
                        let top = all.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                        assert!(top <= gc + slack * energy.sqrt(), "{name} M = {m}");
                        let shortcut = gc > 0.0 && plan.surely_no_signal(gc, energy.sqrt(), sigma);
                        let with = plan.estimate(p, sigma, &mut s1);
                        let without = full.estimate(p, sigma, &mut s2);
                        assert_eq!(with, without, "{name} M = {m} {offset:?} {sigma:?} {p:?}");
                        if shortcut {
                            assert_eq!(without.validity, Validity::NoSignal);
                            fired += 1;
                        }
                        pixels += 1;
                    }
                    let mut lane_major = vec![0.0; m * LANES];
                    for (l, p) in px.iter().enumerate() {
                        for i in 0..m {
                            lane_major[i * LANES + l] = p[i];
                        }
                    }
                    let ones = [1.0; LANES];
                    let lane_sigma = sigma.map(|_| &ones[..]);
                    plan.estimate_lanes(&lane_major, lane_sigma, &mut s1, &mut o1);
                    full.estimate_lanes(&lane_major, lane_sigma, &mut s2, &mut o2);
                    assert_eq!(o1.validity, o2.validity, "{name} M = {m} {offset:?}");
                    for l in 0..LANES {
                        let same = |x: f64, y: f64| x == y || (x.is_nan() && y.is_nan());
                        assert!(
                            same(o1.path_m[l], o2.path_m[l])
                                && same(o1.amplitude[l], o2.amplitude[l])
                                && same(o1.crlb_m[l], o2.crlb_m[l]),
                            "{name} M = {m}: {o1:?} vs {o2:?}"
                        );
                    }
                }
            }
        }
    }
    // The shortcut is not dead code: it decides a good part of these weak pixels.
    assert!(
        fired * 5 > pixels,
        "the shortcut decided {fired} of {pixels} pixels"
    );
}

#[test]
fn solve_finds_the_solution_and_refuses_a_singular_system() {
    let a = [
        [4.0, 1.0, 0.0, 2.0],
        [1.0, 3.0, 1.0, 0.0],
        [0.0, 1.0, 5.0, 1.0],
        [2.0, 0.0, 1.0, 6.0],
    ];
    let x = [1.0, -2.0, 0.5, 3.0];
    let r: [f64; 4] = std::array::from_fn(|i| (0..4).map(|j| a[i][j] * x[j]).sum());
    let got = solve(a, r).unwrap();
    assert!(
        got.iter().zip(x).all(|(g, x)| (g - x).abs() < 1e-12),
        "{got:?}"
    );
    // A zero first pivot needs the row swap.
    let got = solve([[0.0, 1.0], [1.0, 0.0]], [2.0, 3.0]).unwrap();
    assert_eq!(got, [3.0, 2.0]);
    assert_eq!(solve([[1.0, 2.0], [2.0, 4.0]], [1.0, 2.0]), None);
}

/// Noiseless pixels at every fine point: the fitted start (`fix_offset`) puts the
/// search in the peak's cell or next to it for nearly all, where the parabola alone
/// (on the LiFi reference) misses by more for most; for both references, uniform and
/// sparse delays.
#[test]
fn the_fitted_start_lands_next_to_the_peak() {
    let lifi = crate::depth::model_curves::Source::LiFiMax.model().0;
    let gauss = ReferenceCurve::from_fn(-30e-9, 30e-9, 6001, |x| {
        (-(x / 3e-9).powi(2)).exp() * (1.0 + 0.2 * (x / 2e-9).cos())
    })
    .unwrap();
    let uniform = |m: usize| -> Vec<f64> { (0..m).map(|i| i as f64 * 10e-9 / m as f64).collect() };
    let sparse: Vec<f64> = [0.0, 1.0, 4.0, 6.0, 13.0, 17.0, 20.0, 23.0]
        .iter()
        .map(|k| k * 10e-9 / 23.0)
        .collect();
    for (name, c) in [("LiFi", &lifi), ("Gaussian", &gauss)] {
        for delays in [uniform(16), uniform(8), sparse.clone()] {
            let plan = MlPlan::new(c, &delays, &MlParams::default()).unwrap();
            let (mp, kc) = (plan.mp, plan.coarse_index.len());
            let row = |j: usize| &plan.fine[j * 2 * mp..j * 2 * mp + plan.m];
            let (mut fit, mut parabola, mut n) = (0, 0, 0);
            for js in 0..plan.n_fine {
                let t = row(js);
                let g: Vec<f64> = (0..kc)
                    .map(|c| {
                        row(plan.coarse_index[c])
                            .iter()
                            .zip(t)
                            .map(|(a, b)| a * b)
                            .sum()
                    })
                    .collect();
                let c = (0..kc).fold(0, |b, c| if g[c] > g[b] { c } else { b });
                let curv = if c > 0 && c + 2 < kc {
                    g[c - 1] - 2.0 * g[c] + g[c + 1]
                } else {
                    0.0
                };
                if curv >= 0.0 {
                    continue;
                }
                let x = (0.5 * (g[c - 1] - g[c + 1]) / curv).clamp(-1.0, 1.0);
                let best = plan.coarse_index[c] as f64;
                let start = |off: f64| (best + off * plan.coarse as f64).floor();
                let near = |j: f64| (j - js as f64).abs() <= 1.0;
                fit += usize::from(near(start(plan.fix_offset(c, x))));
                parabola += usize::from(near(start(x)));
                n += 1;
            }
            let (fit, parabola) = (fit as f64 / n as f64, parabola as f64 / n as f64);
            assert!(
                n > 500,
                "{name}, {} delays: {n} interior points",
                delays.len()
            );
            assert!(
                fit >= 0.9 && fit >= parabola,
                "{name}, {} delays: fitted start next to the peak for {fit:.3} of the points, \
                 the parabola's for {parabola:.3}",
                delays.len()
            );
            if name == "LiFi" && delays.len() == 16 {
                assert!(parabola < 0.5, "the parabola alone: {parabola:.3}");
            }
        }
    }
}

/// The lanes' start offsets are the per-pixel ones, bit for bit.
#[cfg(target_arch = "x86_64")]
#[test]
fn the_lanes_fix_the_start_as_one_pixel_does() {
    if !avx2_available() {
        eprintln!("this CPU has no AVX2 + FMA: no lanes to compare");
        return;
    }
    let lifi = crate::depth::model_curves::Source::LiFiMax.model().0;
    let delays: Vec<f64> = (0..16).map(|i| i as f64 * 10e-9 / 16.0).collect();
    let plan = MlPlan::new(&lifi, &delays, &MlParams::default()).unwrap();
    let kc = plan.coarse_index.len();
    let mut rng = pptof_base::rng::Rng::new(3);
    for _ in 0..200 {
        let cand: [usize; 8] = std::array::from_fn(|_| (rng.uniform() * kc as f64) as usize % kc);
        let x: [f64; 8] = std::array::from_fn(|_| 2.0 * rng.uniform() - 1.0);
        let one: [f64; 8] = std::array::from_fn(|l| plan.fix_offset(cand[l], x[l]));
        // SAFETY: AVX2 and FMA checked above, AVX-512F where it is used.
        let four = unsafe {
            let c4 = [cand[0], cand[1], cand[2], cand[3]];
            avx2::v::to_array(
                plan.fix_offset_lanes(&c4, std::arch::x86_64::_mm256_loadu_pd(x.as_ptr())),
            )
        };
        assert_eq!(
            four.map(f64::to_bits),
            [0, 1, 2, 3].map(|l| one[l].to_bits())
        );
        if !avx512_available() {
            println!("no AVX-512F on this CPU: the eight-lane offsets are not compared");
        } else {
            let eight = unsafe {
                avx512_fine::w::to_array(
                    plan.fix_offset_lanes8(&cand, std::arch::x86_64::_mm512_loadu_pd(x.as_ptr())),
                )
            };
            assert_eq!(eight.map(f64::to_bits), one.map(f64::to_bits));
        }
    }
}

/// Where the closed form is taken (residual >= CLOSED_MIN of the energy) it is the
/// summed residual to 2e-10 (9e-11 seen); elsewhere the sum itself is taken. Pixels of every SNR
/// from -30 to 120 dB, in every kind of cell, so both branches occur.
#[test]
fn the_closed_form_residual_is_the_summed_one_where_it_is_used() {
    let lifi = crate::depth::model_curves::Source::LiFiMax.model().0;
    let mut rng = pptof_base::rng::Rng::new(5);
    let (mut closed_used, mut summed) = (0, 0);
    for m in [3, 4, 8, 13, 16] {
        let delays: Vec<f64> = (0..m).map(|i| i as f64 * 10e-9 / m as f64).collect();
        for offset in [Offset::Free, Offset::Zero] {
            let params = MlParams {
                offset,
                ..MlParams::default()
            };
            let plan = MlPlan::new(&lifi, &delays, &params).unwrap();
            let n = plan.n_fine;
            let row = |r: usize, slope: bool| {
                &plan.fine[r * 2 * plan.mp + if slope { plan.mp } else { 0 }..][..m]
            };
            let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
            for _ in 0..400 {
                let j = rng.below(n as u64) as usize;
                let k = (j + 1).min(n - 1);
                let t = rng.uniform();
                let snr_db = -30.0 + 150.0 * rng.uniform();
                let sigma = 10f64.powf(-snr_db / 20.0);
                let a = 0.5 + rng.uniform();
                let mt: Vec<f64> = row(j, false)
                    .iter()
                    .map(|c| a * c + sigma * rng.normal())
                    .collect();
                let (g0, d0) = (dot(&mt, row(j, false)), dot(&mt, row(j, true)));
                let (g1, d1) = (dot(&mt, row(k, false)), dot(&mt, row(k, true)));
                let g = hermite(g0, g1, d0, d1, t);
                let energy = dot(&mt, &mt);
                let sum = plan.residual(&mt, j, t, g);
                let closed = residual_closed(energy, g, hermite_weights(t), &plan.gram[j]);
                let taken = plan.residual_of_fit(&mt, energy, j, t, g);
                if closed >= CLOSED_MIN * energy {
                    closed_used += 1;
                    assert_eq!(taken.to_bits(), closed.to_bits());
                    assert!(
                        (closed - sum).abs() <= 2e-10 * sum,
                        "M = {m}, {snr_db:.0} dB: closed {closed:e}, summed {sum:e}"
                    );
                } else {
                    summed += 1;
                    assert_eq!(taken.to_bits(), sum.to_bits());
                }
            }
        }
    }
    assert!(
        closed_used > 1000 && summed > 500,
        "{closed_used} closed, {summed} summed"
    );
}

#[test]
fn hermite_argmax_finds_the_maximum_of_the_cubic() {
    // g(t) = -(t - 0.3)^2 sampled: g0 = -0.09, g1 = -0.49, d0 = 0.6, d1 = -1.4.
    let t = hermite_argmax(-0.09, -0.49, 0.6, -1.4);
    assert!((t - 0.3).abs() < 1e-12, "{t}");
    // A genuine cubic: g = t - t^3 has its maximum at 1/sqrt(3).
    let t = hermite_argmax(0.0, 0.0, 1.0, -2.0);
    assert!((t - 1.0 / 3f64.sqrt()).abs() < 1e-12, "{t}");
    assert!((hermite(0.0, 0.0, 1.0, -2.0, 0.5) - (0.5 - 0.125)).abs() < 1e-15);
}

/// The fit test: with sigma known, a pixel holding two echoes far apart (a footprint
/// across a depth edge) leaves a residual no single echo explains and is `Mixed`; a pixel
/// with one echo is flagged at the rate asked, and the test changes nothing without it.
#[test]
fn the_fit_test_flags_two_echoes_and_spares_one() {
    let c = ReferenceCurve::from_fn(-40e-9, 40e-9, 8001, |x| (-(x / 3e-9).powi(2)).exp()).unwrap();
    let delays: Vec<f64> = (0..16).map(|i| i as f64 * 0.8e-9).collect();
    let rate = 1e-2;
    let with = MlPlan::new(
        &c,
        &delays,
        &MlParams {
            fit_false_alarm: Some(rate),
            ..MlParams::default()
        },
    )
    .unwrap();
    let without = MlPlan::new(&c, &delays, &MlParams::default()).unwrap();
    let mut s = vec![0.0; with.scratch_len()];
    let mut rng = pptof_base::rng::Rng::new(8);
    let trials = 4000;
    let (mut single_flagged, mut double_flagged) = (0, 0);
    for _ in 0..trials {
        let tau = 3e-9 + 6e-9 * rng.uniform();
        let one: Vec<f64> = delays
            .iter()
            .map(|&d| 50.0 * c.eval(d - tau) + 2.0 + rng.normal())
            .collect();
        // Two echoes 2.5 ns apart, 60/40.
        let two: Vec<f64> = delays
            .iter()
            .map(|&d| 30.0 * c.eval(d - tau) + 20.0 * c.eval(d - tau - 2.5e-9) + 2.0 + rng.normal())
            .collect();
        let e1 = with.estimate(&one, Some(1.0), &mut s);
        single_flagged += (e1.validity == Validity::Mixed) as usize;
        let e2 = with.estimate(&two, Some(1.0), &mut s);
        double_flagged += (e2.validity == Validity::Mixed) as usize;
        if e2.validity == Validity::Mixed {
            assert!(e2.crlb_path_m.is_none() && e2.amplitude > 0.0);
        }
        // Without the test, or with the noise estimated from the residual, never.
        assert_ne!(
            without.estimate(&two, Some(1.0), &mut s).validity,
            Validity::Mixed
        );
        assert_ne!(with.estimate(&two, None, &mut s).validity, Validity::Mixed);
    }
    let p = single_flagged as f64 / trials as f64;
    assert!(
        (p - rate).abs() < 4.0 * (rate / trials as f64).sqrt(),
        "one echo flagged at {p}"
    );
    assert!(
        double_flagged as f64 > 0.99 * trials as f64,
        "two echoes: {double_flagged}"
    );
}
