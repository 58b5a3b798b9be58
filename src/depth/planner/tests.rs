use super::*;
use crate::depth::ml::{MlParams, MlPlan};
use crate::depth::model_curves::Source;
use crate::depth::planner::lobes::Rivals;
use pptof_base::rng::Rng;

/// The LiFiMAX model curve, a 0-10 ns window and the taus whose peaks fall in its middle.
fn setting() -> (ReferenceCurve, (u32, u32), Vec<f64>) {
    let (r, window) = Source::LiFiMax.model();
    let peak = r.peak_lag();
    let taus = (0..33)
        .map(|k| 3e-9 - peak + 4e-9 * k as f64 / 32.0)
        .collect();
    (r, (0, (window * 1e12) as u32), taus)
}

fn limits(window_ps: (u32, u32)) -> Limits {
    Limits {
        min_delays: MIN_DELAYS,
        max_delays: 8,
        max_frames_per_delay: 10_000,
        window_ps,
        min_spacing_ps: 200,
    }
}

/// `n` pixels cycling through `kinds` of (amplitude, one frame's noise), all with
/// |dz/dpath| = `dz`: their amplitudes, noises and population.
fn pixels(kinds: &[(f64, f64)], n: usize, dz: f64) -> (Vec<f64>, Vec<f64>, Population) {
    let amp: Vec<f64> = (0..n).map(|i| kinds[i % kinds.len()].0).collect();
    let sig: Vec<f64> = (0..n).map(|i| kinds[i % kinds.len()].1).collect();
    let pop = Population::new(&amp, &sig, &vec![dz; n], 1.0);
    (amp, sig, pop)
}

/// The tau of `taus` whose bound with delays `ds` (s) is the worst.
fn worst_tau(r: &ReferenceCurve, ds: &[f64], taus: &[f64]) -> f64 {
    let bound = |t: f64| crlb_tau(r, ds, t, 1.0, 1.0, Offset::Free).unwrap();
    taus.iter()
        .copied()
        .max_by(|a, b| bound(*a).total_cmp(&bound(*b)))
        .unwrap()
}

/// Q(h) for n equal pixels against the closed forms: the median and p99 of |N(0, 1)|, and
/// the quantile c of the largest of n, (1 - 2 Q(x))^n = c, at c = 0.5 and the default 0.9.
#[test]
fn the_quantile_factors_are_those_of_the_normal() {
    let pop = Population::new(
        &[1.0; 1000],
        &[1.0 / SPEED_OF_LIGHT; 1000],
        &[1.0; 1000],
        1.0,
    );
    assert!((pop.quantile_factor(Quantile::Median) - 0.674_49).abs() < 1e-4);
    assert!((pop.quantile_factor(Quantile::P99) - 2.575_83).abs() < 1e-4);
    let half = pop.quantile_factor(Quantile::Max { confidence: 0.5 });
    let p = (1.0 - 2.0 * normal_tail(half)).powi(1000);
    assert!((p - 0.5).abs() < 1e-6, "{p}");
    let x = pop.quantile_factor(Quantile::MAX);
    let p = (1.0 - 2.0 * normal_tail(x)).powi(1000);
    assert!((p - 0.9).abs() < 1e-6, "{p}");
    assert!(x > half);
    // Weighted: 10 entries standing for 100 pixels each are 1000 pixels.
    let w = Population::new(&[1.0; 10], &[1.0 / SPEED_OF_LIGHT; 10], &[1.0; 10], 100.0);
    assert_eq!(w.pixels(), 1000.0);
    assert!((w.quantile_factor(Quantile::MAX) - x).abs() < 1e-9);
    // Dark pixels (a = 0), NaN noise and zero factors are left out.
    let mixed = Population::new(
        &[0.0, 1.0, f64::NAN, 1.0],
        &[1.0, 1.0, 1.0, 0.0],
        &[1.0; 4],
        1.0,
    );
    assert_eq!(mixed.pixels(), 1.0);
}

/// The prediction against the ML estimator itself: 20,000 pixels of three brightnesses at
/// the range's worst tau, K frames of Gaussian noise averaged, estimated with the noise
/// known. The measured median, p99 and largest |z error| are within 10, 10 and 20 % of
/// the predicted ones.
#[test]
fn predictions_match_the_estimator_at_the_worst_tau() {
    let (r, window, taus) = setting();
    let n = 20_000;
    let dz = 0.5;
    let (amp, sig, pop) = pixels(&[(1.0, 0.02), (2.0, 0.02), (4.0, 0.05)], n, dz);
    let problem = Problem {
        reference: &r,
        population: &pop,
        taus: taus.clone(),
        rivals: None,
    };
    let delays = Problem::uniform(5, window);
    let k = 4;
    let predicted = problem.predict(&delays, k, 0.5);
    let ds: Vec<f64> = delays.iter().map(|d| d.seconds()).collect();
    let worst = worst_tau(&r, &ds, &taus);
    let plan = MlPlan::new(&r, &ds, &MlParams::default()).unwrap();
    let mut work = vec![0.0; plan.scratch_len()];
    let mut rng = Rng::new(17);
    let mut errors = Vec::with_capacity(n);
    let mut m = vec![0.0; ds.len()];
    for i in 0..n {
        let sd = sig[i] / (k as f64).sqrt();
        for (mj, &s) in m.iter_mut().zip(&ds) {
            *mj = amp[i] * r.eval(s - worst) + 0.3 + sd * rng.normal();
        }
        let e = plan.estimate(&m, Some(sd), &mut work);
        assert!(e.validity.is_valid(), "pixel {i}: {:?}", e.validity);
        errors.push(((e.path_m - worst * SPEED_OF_LIGHT) * dz).abs());
    }
    errors.sort_by(f64::total_cmp);
    let median = errors[n / 2];
    let p99 = errors[n * 99 / 100];
    let max = errors[n - 1];
    let close = |got: f64, want: f64, tol: f64| (got / want - 1.0).abs() < tol;
    assert!(
        close(median, predicted.median_m, 0.1),
        "{median} vs {predicted:?}"
    );
    assert!(close(p99, predicted.p99_m, 0.1), "{p99} vs {predicted:?}");
    assert!(close(max, predicted.max_m, 0.2), "{max} vs {predicted:?}");
}

/// A plan meets its target with the fewest frames per delay its set allows (one fewer
/// would miss), keeps its delays on the grid, in the window and apart, and its set is no
/// worse than the uniform one it started from.
#[test]
fn a_plan_is_the_cheapest_that_meets_the_target() {
    let (r, window, taus) = setting();
    let pop = Population::new(&[1.0; 100], &[0.005; 100], &[0.5; 100], 1000.0);
    let problem = Problem {
        reference: &r,
        population: &pop,
        taus,
        rivals: None,
    };
    for q in [Quantile::MAX, Quantile::P99, Quantile::Median] {
        let target = 0.002;
        let p = problem.plan(target, q, &limits(window)).unwrap();
        assert!(p.predicted.get(q) <= target, "{q:?}: {p:?}");
        if p.frames_per_delay > 1 {
            let fewer = problem.predict(&p.delays, p.frames_per_delay - 1, DEFAULT_CONFIDENCE);
            assert!(fewer.get(q) > target, "{q:?}: {p:?}");
        }
        let ps: Vec<u32> = p.delays.iter().map(|d| d.0).collect();
        assert!(ps
            .iter()
            .all(|&d| d % 10 == 0 && (window.0..=window.1).contains(&d)));
        assert!(ps.windows(2).all(|w| w[1] >= w[0] + 200), "{ps:?}");
        let m = p.delays.len();
        let ds = |s: &[DelayPs]| s.iter().map(|d| d.seconds()).collect::<Vec<_>>();
        let uniform = Problem::uniform(m, window);
        assert!(problem.worst_bound(&ds(&p.delays)) <= problem.worst_bound(&ds(&uniform)));
        // No plan of fewer raw frames exists among the uniform sets either.
        for mu in MIN_DELAYS..=8 {
            let g = problem.worst_bound(&ds(&Problem::uniform(mu, window)));
            let k = ((g * pop.quantile_factor(q) / target).powi(2)).ceil() as usize;
            assert!(
                mu * k.max(1) >= p.raw_frames(),
                "{q:?}: uniform M = {mu} K = {k}"
            );
        }
    }
}

/// What cannot be planned says why: no pixels, a window too narrow for four delays at the
/// spacing, a target beyond the frame limit, a target that is not a precision.
#[test]
fn what_cannot_be_planned_is_refused_with_the_reason() {
    let (r, window, taus) = setting();
    let empty = Population::new(&[0.0], &[1.0], &[1.0], 1.0);
    let p = Problem {
        reference: &r,
        population: &empty,
        taus: taus.clone(),
        rivals: None,
    };
    assert_eq!(
        p.plan(0.01, Quantile::MAX, &limits(window)),
        Err(PlanError::EmptyPopulation)
    );
    let pop = Population::new(&[1.0], &[0.05], &[0.5], 1.0);
    let p = Problem {
        reference: &r,
        population: &pop,
        taus,
        rivals: None,
    };
    let narrow = Limits {
        window_ps: (1000, 1500),
        ..limits(window)
    };
    assert!(matches!(
        p.plan(0.01, Quantile::MAX, &narrow),
        Err(PlanError::WindowTooNarrow { .. })
    ));
    let few = Limits {
        max_frames_per_delay: 2,
        ..limits(window)
    };
    let e = p.plan(1e-6, Quantile::MAX, &few).unwrap_err();
    assert!(matches!(e, PlanError::Unreachable { .. }), "{e}");
    assert!(e.to_string().contains("best:"), "{e}");
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            p.plan(bad, Quantile::MAX, &limits(window)),
            Err(PlanError::Input(_))
        ));
    }
    for bad in [0.0, 1.0, -0.5, 1.5, f64::NAN] {
        let e = p
            .plan(0.01, Quantile::Max { confidence: bad }, &limits(window))
            .unwrap_err();
        assert!(
            matches!(&e, PlanError::Input(m) if m.contains("confidence")),
            "{bad}: {e}"
        );
    }
}

/// `max` at a confidence c is met by that share of frames: 400 frames of 500 pixels of two
/// brightnesses at the range's worst tau through the ML estimator, each frame's worst
/// |z error| against the predicted max. At c = 0.9 the share of frames within it is
/// 0.9 +- 4 binomial standard deviations (0.06), at c = 0.5 it is 0.5 +- 0.1, and the 0.9
/// prediction exceeds the 0.5 one.
#[test]
fn a_max_plan_is_met_by_its_confidence_of_frames() {
    let (r, window, taus) = setting();
    let n = 500;
    // Bright enough that the estimator is efficient: at 4x this noise the frames' worst
    // errors have heavier tails than the bound's Gaussian (the threshold effect; 0.71 and
    // 0.24 of frames within the 0.9 and 0.5 predictions), which the planner does not model.
    let dz = 0.5;
    let (amp, sig, pop) = pixels(&[(1.0, 0.005), (3.0, 0.0075)], n, dz);
    let problem = Problem {
        reference: &r,
        population: &pop,
        taus: taus.clone(),
        rivals: None,
    };
    let delays = Problem::uniform(6, window);
    let ds: Vec<f64> = delays.iter().map(|d| d.seconds()).collect();
    let worst = worst_tau(&r, &ds, &taus);
    let at_90 = problem.predict(&delays, 1, 0.9).max_m;
    let at_50 = problem.predict(&delays, 1, 0.5).max_m;
    assert!(at_90 > at_50, "{at_90} vs {at_50}");
    let plan = MlPlan::new(&r, &ds, &MlParams::default()).unwrap();
    let mut work = vec![0.0; plan.scratch_len()];
    let mut rng = Rng::new(29);
    let mut m = vec![0.0; ds.len()];
    let frames = 400;
    let (mut within_90, mut within_50) = (0, 0);
    for _ in 0..frames {
        let mut frame_worst = 0.0f64;
        for i in 0..n {
            for (mj, &s) in m.iter_mut().zip(&ds) {
                *mj = amp[i] * r.eval(s - worst) + 0.3 + sig[i] * rng.normal();
            }
            let e = plan.estimate(&m, Some(sig[i]), &mut work);
            assert!(e.validity.is_valid(), "{:?}", e.validity);
            frame_worst = frame_worst.max(((e.path_m - worst * SPEED_OF_LIGHT) * dz).abs());
        }
        within_90 += usize::from(frame_worst <= at_90);
        within_50 += usize::from(frame_worst <= at_50);
    }
    let share_90 = within_90 as f64 / frames as f64;
    let share_50 = within_50 as f64 / frames as f64;
    assert!(
        (share_90 - 0.9).abs() <= 0.06,
        "{share_90} of frames within {at_90}"
    );
    assert!(
        (share_50 - 0.5).abs() <= 0.1,
        "{share_50} of frames within {at_50}"
    );
}

/// The separation's pass probability is the keep share at the keep separation (rho = 1,
/// its most demanding form), rises with the separation, and a pixel without rivals
/// always passes.
#[test]
fn the_keep_separation_passes_its_share() {
    let z = 4.753;
    for keep in [0.9, 0.95, 0.999] {
        let s = lobes::keep_separation(keep, z);
        let p = lobes::pass_probability(s, 1.0 - 1e-12, z);
        assert!((p - keep).abs() < 1e-6, "keep {keep}: s {s}, p {p}");
        assert!(lobes::pass_probability(s, 0.5, z) > keep);
        assert!(lobes::pass_probability(0.9 * s, 1.0 - 1e-12, z) < keep);
    }
    assert_eq!(lobes::pass_probability(0.1, -1.0, z), 1.0);
    assert_eq!(lobes::pass_probability(f64::NAN, 0.9, z), 0.0);
}

/// Against the estimator's own test: over a 10 ns window the set planned for precision
/// alone cannot tell the target from a side lobe at the frames its precision needs, so
/// the estimator keeps few of its pixels; the plan that weighs the test predicts it keeps
/// at least the stated share, and the estimator, running the test at the plan's frames on
/// pixels at random taus of the range, keeps at least that share (less three binomial
/// errors), all within five bounds.
#[test]
fn a_plan_that_weighs_the_test_keeps_its_share_through_it() {
    let (r, window, taus) = setting();
    let n = 2000;
    let (amp, sig, pop) = pixels(&[(1.0, 0.1), (2.0, 0.1)], n, 0.5);
    let rivals = Rivals {
        range_s: (0.0, f64::INFINITY),
        false_alarm: 1e-6,
        keep_share: 0.95,
        window_ps: (0, DEFAULT_MAX_PS),
    };
    let problem = Problem {
        reference: &r,
        population: &pop,
        taus: taus.clone(),
        rivals: None,
    };
    let lim = Limits {
        max_delays: 16,
        ..limits(window)
    };
    let alone = problem.plan(0.05, Quantile::P99, &lim).unwrap();
    let weighed = problem
        .with_rivals(Some(rivals))
        .plan(0.05, Quantile::P99, &lim)
        .unwrap();
    let kept = weighed.lobes.unwrap().kept_share;
    assert!(kept >= 0.95, "{weighed:?}");
    let measure = |plan: &Plan| -> (f64, usize) {
        let ds: Vec<f64> = plan.delays.iter().map(|d| d.seconds()).collect();
        let params = MlParams {
            distant_false_alarm: Some(1e-6),
            ..MlParams::default()
        };
        let ml = MlPlan::new(&r, &ds, &params).unwrap();
        let mut work = vec![0.0; ml.scratch_len()];
        let mut rng = Rng::new(5);
        let k = plan.frames_per_delay as f64;
        let (mut valid, mut beyond) = (0, 0);
        let mut m = vec![0.0; ds.len()];
        for i in 0..n {
            let tau = taus[0] + (taus[taus.len() - 1] - taus[0]) * rng.uniform();
            let sd = sig[i] / k.sqrt();
            for (mj, &s) in m.iter_mut().zip(&ds) {
                *mj = amp[i] * r.eval(s - tau) + 0.3 + sd * rng.normal();
            }
            let e = ml.estimate(&m, Some(sd), &mut work);
            if e.validity.is_valid() {
                valid += 1;
                let err = (e.path_m - tau * SPEED_OF_LIGHT).abs();
                if err > 5.0 * e.crlb_path_m.unwrap() {
                    beyond += 1;
                }
            }
        }
        (valid as f64 / n as f64, beyond)
    };
    let (alone_kept, _) = measure(&alone);
    let (weighed_kept, beyond) = measure(&weighed);
    eprintln!("alone {alone:?} kept {alone_kept}; weighed {weighed:?} kept {weighed_kept}");
    let three = 3.0 * (0.95 * 0.05 / n as f64).sqrt();
    assert!(alone_kept < 0.5, "{alone_kept}: {alone:?}");
    assert!(weighed_kept >= 0.95 - three, "{weighed_kept}: {weighed:?}");
    assert_eq!(beyond, 0);
}
