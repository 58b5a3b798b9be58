//! The distant-hypothesis test against side lobes, its rate and its screen.

use super::*;

thread_local! {
    /// Pixels this thread's checks passed by the screen alone.
    pub(super) static SCREENED: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

/// A correlation with LiFiMAX's lobe structure: lobes every 19.6 ns under an envelope
/// that leaves the first side lobes at 0.62 of the peak, over +-100 ns.
fn lobed() -> ReferenceCurve {
    ReferenceCurve::from_fn(-100e-9, 100e-9, 20001, |x| {
        (-(x / 28.4e-9).powi(2)).exp() * (std::f64::consts::TAU * x / 19.6e-9).cos()
    })
    .unwrap()
}

fn run(
    plan: &MlPlan,
    c: &ReferenceCurve,
    delays: &[f64],
    tau: f64,
    a: f64,
    seed: u64,
) -> Vec<PixelEstimate> {
    let mut rng = pptof_base::rng::Rng::new(seed);
    let mut work = vec![0.0; plan.scratch_len()];
    (0..2000)
        .map(|_| {
            let x: Vec<f64> = delays
                .iter()
                .map(|&s| a * c.eval(s - tau) + 5.0 + rng.normal())
                .collect();
            plan.estimate(&x, Some(1.0), &mut work)
        })
        .collect()
}

/// The test as the daemon runs it.
fn tested() -> MlParams {
    MlParams {
        distant_false_alarm: Some(1e-6),
        ..MlParams::default()
    }
}

/// A plan for `delays` with the test at `rate`.
fn plan_at(c: &ReferenceCurve, delays: &[f64], rate: f64) -> MlPlan {
    let params = MlParams {
        distant_false_alarm: Some(rate),
        ..MlParams::default()
    };
    MlPlan::new(c, delays, &params).unwrap()
}

fn valid(e: &[PixelEstimate]) -> usize {
    e.iter().filter(|e| e.validity.is_valid()).count()
}

/// Over a 9 ns window a surface one lobe spacing beyond it fits as a target would:
/// without the test nearly every such pixel is valid, 5.9 m of path off; with it none
/// is, at any brightness.
#[test]
fn a_side_lobe_of_a_surface_beyond_a_narrow_window_is_never_valid() {
    let c = lobed();
    let delays: Vec<f64> = (0..16).map(|i| (17.5 + 0.6 * i as f64) * 1e-9).collect();
    let with = MlPlan::new(&c, &delays, &tested()).unwrap();
    let without = MlPlan::new(&c, &delays, &MlParams::default()).unwrap();
    let beyond = 22e-9 + 19.6e-9;
    for (i, a) in [30.0, 100.0, 300.0, 1000.0, 3000.0].into_iter().enumerate() {
        let off = run(&without, &c, &delays, beyond, a, i as u64);
        assert!(
            valid(&off) > 1900,
            "a = {a}: {} valid without the test",
            valid(&off)
        );
        let on = run(&with, &c, &delays, beyond, a, i as u64);
        assert_eq!(valid(&on), 0, "a = {a}");
    }
}

/// Delays spanning more than a lobe spacing tell the lobes apart: targets inside the
/// window stay valid and within their bound, and a surface beyond it is never valid
/// (it is "peak outside the window" or ambiguous).
#[test]
fn a_wide_window_keeps_its_targets_and_refuses_the_surfaces_beyond_it() {
    let c = lobed();
    let delays: Vec<f64> = (0..16).map(|i| 3e-9 * i as f64).collect();
    let plan = MlPlan::new(&c, &delays, &tested()).unwrap();
    for (i, tau) in [5e-9, 12e-9, 22.5e-9, 31e-9, 40e-9].into_iter().enumerate() {
        let e = run(&plan, &c, &delays, tau, 300.0, 10 + i as u64);
        assert!(valid(&e) >= 1990, "tau {tau:e}: {} valid", valid(&e));
        for e in e.iter().filter(|e| e.validity.is_valid()) {
            let err = (e.path_m - tau * SPEED_OF_LIGHT).abs();
            assert!(err < 5.0 * e.crlb_path_m.unwrap(), "tau {tau:e}: {e:?}");
        }
    }
    for tau in [64e-9, 70e-9] {
        let e = run(&plan, &c, &delays, tau, 300.0, 3);
        assert_eq!(valid(&e), 0, "tau {tau:e}");
    }
}

/// The stated rate holds at every brightness: at 5 %, over gains that put the
/// amplitude A = a |u~| / sigma from below to far above the worst case z / sqrt(1 -
/// rho^2), a surface one lobe spacing beyond the window passes at most at 5 % (plus
/// three binomial standard deviations).
#[test]
fn the_rate_holds_at_the_worst_brightness() {
    let c = lobed();
    let delays: Vec<f64> = (0..16).map(|i| (17.5 + 0.6 * i as f64) * 1e-9).collect();
    let rate = 0.05;
    let plan = plan_at(&c, &delays, rate);
    let beyond = 22e-9 + 19.6e-9;
    let limit = rate + 3.0 * (rate * (1.0 - rate) / 2000.0).sqrt();
    let mut worst: f64 = 0.0;
    for (i, a) in [100.0, 300.0, 1e3, 3e3, 1e4, 3e4, 1e5]
        .into_iter()
        .enumerate()
    {
        let e = run(&plan, &c, &delays, beyond, a, 20 + i as u64);
        let passed = valid(&e) as f64 / e.len() as f64;
        worst = worst.max(passed);
        assert!(passed <= limit, "a = {a}: {passed} passed");
    }
    // Not by refusing everything: at the same rate a window that spans a lobe spacing
    // keeps its own targets.
    let wide: Vec<f64> = (0..16).map(|i| 3e-9 * i as f64).collect();
    let plan = plan_at(&c, &wide, rate);
    let e = run(&plan, &c, &wide, 22e-9, 300.0, 40);
    assert!(
        valid(&e) > 1990,
        "{} of the window's own targets valid",
        valid(&e)
    );
    eprintln!("worst pass rate of the surface beyond: {worst}");
}

/// The screen passes only what the full grid would: over windows narrow (its rivals
/// stated within half a lobe, as the daemon's benches run it) and wide, targets from
/// below detection to bright, inside the window, at its edges and one lobe spacing
/// beyond it, every verdict with the screen is the verdict without it; and it spares
/// the grid for most bright pixels (else it saves nothing).
#[test]
fn the_screen_decides_as_the_full_grid_does() {
    let c = lobed();
    let narrow: Vec<f64> = (0..16).map(|i| (17.5 + 0.6 * i as f64) * 1e-9).collect();
    let wide: Vec<f64> = (0..16).map(|i| 3e-9 * i as f64).collect();
    let half = 0.5 * c.main_lobe_width();
    let stated = MlParams {
        distant_range_s: Some((17.5e-9 - half, 26.5e-9 + half)),
        ..tested()
    };
    let (mut screened, mut bright) = (0, 0);
    for (delays, params, taus) in [
        (
            &narrow,
            &stated,
            vec![17.6e-9, 20e-9, 22e-9, 26.4e-9, 27.5e-9],
        ),
        (&narrow, &tested(), vec![20e-9, 22e-9 + 19.6e-9]),
        (&wide, &tested(), vec![1e-9, 12e-9, 22.5e-9, 44e-9, 64e-9]),
    ] {
        let plan = MlPlan::new(&c, delays, params).unwrap();
        let mut full = plan.clone();
        full.distant.as_mut().unwrap().rho_max.fill(1.0);
        for (i, &tau) in taus.iter().enumerate() {
            for (q, a) in [8.0, 15.0, 30.0, 100.0, 1000.0].into_iter().enumerate() {
                let seed = (i * 10 + q) as u64;
                let before = SCREENED.with(|n| n.get());
                let on = run(&plan, &c, delays, tau, a, seed);
                let passed = SCREENED.with(|n| n.get()) - before;
                let off = run(&full, &c, delays, tau, a, seed);
                assert_eq!(SCREENED.with(|n| n.get()), before + passed);
                for (x, y) in on.iter().zip(&off) {
                    assert_eq!(x.validity, y.validity, "tau {tau:e}, a {a}: {x:?} {y:?}");
                }
                // The bright targets that stay valid (none of the narrow window
                // without stated surfaces: there every pixel is a close call).
                if a >= 100.0 && tau < 30e-9 {
                    bright += valid(&on);
                    screened += passed;
                }
            }
        }
    }
    eprintln!("screened {screened} of {bright} bright valid pixels");
    assert!(
        screened * 2 > bright,
        "{screened} of {bright} bright valid pixels screened"
    );
}

/// The staged search (the fine templates, then the exact one) finds each rival lobe's
/// maximum: for noisy pixels of surfaces at random delays, at every grid point that is a
/// local maximum of g, a level just below the lobe's maximum (a dense scan of g over the
/// same two cells, a thousandth of a cell apart) is reached and one just above is not,
/// both where the fine templates decide (1e-4 |m~| off) and where only the exact search
/// can (3e-6 |m~| off, inside the fine parabola's slack).
#[test]
fn the_staged_search_finds_each_lobes_maximum() {
    let c = lobed();
    // Seven delays over 13 ns: templates that vary fast over the grid.
    let delays: Vec<f64> = [12.98, 13.98, 17.18, 17.39, 23.14, 25.86, 26.16]
        .iter()
        .map(|d| d * 1e-9)
        .collect();
    let mut d = Distant::new(&c, &delays, Offset::Free, (0.0, 80e-9), 0.4e-9, 1e-6).unwrap();
    d.prepare_fine();
    assert!(d.fine_slack < 1e-3, "{}", d.fine_slack);
    let mut rng = pptof_base::rng::Rng::new(7);
    let mut checked = 0;
    for _ in 0..40 {
        let tau = 80e-9 * rng.uniform();
        let m: Vec<f64> = delays
            .iter()
            .map(|&s| 50.0 * c.eval(s - tau) + 3.0 + rng.normal())
            .collect();
        let mu = mean(&m);
        let x: Vec<f64> = m.iter().map(|v| v - mu).collect();
        let norm = x.iter().map(|v| v * v).sum::<f64>().sqrt();
        let mt: Vec<f32> = x.iter().map(|&v| v as f32).collect();
        let g = |t: f64| -> f64 {
            let u = template(&c, &delays, Offset::Free, t);
            x.iter().zip(&u).map(|(a, b)| a * b).sum()
        };
        let n = d.len();
        let grid: Vec<f64> = (0..n).map(|k| g(d.taus[k])).collect();
        for k in 1..n - 1 {
            if !(grid[k] >= grid[k - 1] && grid[k] >= grid[k + 1]) {
                continue;
            }
            let (l, r) = (grid[k - 1], grid[k + 1]);
            let curv = l - 2.0 * grid[k] + r;
            let vertex = if curv < 0.0 {
                0.5 * (l - r) / curv
            } else {
                0.0
            };
            let (a, b) = (d.taus[k - 1], d.taus[k + 1]);
            let dense = (0..=2000)
                .map(|q| g(a + (b - a) * q as f64 / 2000.0))
                .fold(f64::NEG_INFINITY, f64::max);
            for off in [1e-4, 3e-6] {
                let below = d.rival_reaches((&m, &mt), mu, (k, vertex), dense - off * norm, norm);
                let top = below.unwrap_or_else(|| panic!("k {k}: {dense} - {off} not reached"));
                assert!(
                    (top - dense).abs() < 2e-6 * norm,
                    "k {k}: {top} against {dense}"
                );
                let above = d.rival_reaches((&m, &mt), mu, (k, vertex), dense + off * norm, norm);
                assert!(above.is_none(), "k {k}: {dense} + {off} reached: {above:?}");
            }
            checked += 1;
        }
    }
    assert!(checked > 100, "{checked} lobes checked");
}

/// The exact search's slopes are g's (central differences), and its Newton steps find
/// the maximum the golden-section search finds, over 400 brackets of two fine cells at
/// random delays across the lobes (5 to 75 ns), for both offsets.
#[test]
fn newtons_maximum_is_the_golden_searchs() {
    let c = lobed();
    let delays: Vec<f64> = [12.98, 13.98, 17.18, 17.39, 23.14, 25.86, 26.16]
        .iter()
        .map(|d| d * 1e-9)
        .collect();
    let mut rng = pptof_base::rng::Rng::new(11);
    for offset in [Offset::Free, Offset::Zero] {
        let d = Distant::new(&c, &delays, offset, (0.0, 80e-9), 0.4e-9, 1e-6).unwrap();
        let hf = 0.4e-9 / 16.0;
        for _ in 0..400 {
            let tau = 80e-9 * rng.uniform();
            let m: Vec<f64> = delays
                .iter()
                .map(|&s| 50.0 * c.eval(s - tau) + 3.0 + rng.normal())
                .collect();
            let mu = match offset {
                Offset::Free => mean(&m),
                Offset::Zero => 0.0,
            };
            let norm = m.iter().map(|v| (v - mu).powi(2)).sum::<f64>().sqrt();
            let t = 5e-9 + 70e-9 * rng.uniform();
            let (g, d1, d2) = d.g_and_slopes(&m, mu, t);
            let e = 1e-13;
            let (gm, gp) = (
                d.g_and_slopes(&m, mu, t - e).0,
                d.g_and_slopes(&m, mu, t + e).0,
            );
            assert!(g.is_finite() && d1.is_finite() && d2.is_finite());
            let (n1, n2) = ((gp - gm) / (2.0 * e), (gp - 2.0 * g + gm) / (e * e));
            assert!((d1 - n1).abs() < 1e-4 * norm / 1e-9, "g' {d1} against {n1}");
            assert!(
                (d2 - n2).abs() < 2e-2 * norm / 1e-18,
                "g'' {d2} against {n2}"
            );
            let bracket = (t - hf, t + hf);
            let newton = d.exact_max(&m, mu, bracket, f64::NEG_INFINITY);
            let golden = d.golden_max(&m, mu, bracket);
            assert!(
                newton >= golden - 1e-9 * norm,
                "{offset:?} at {t}: Newton {newton} below golden {golden}"
            );
        }
    }
}

/// A set spread across lobes (the planner's seven delays for the 1 m room): its
/// parabola slack is large on the coarse grid, so the plan halves the grid, and targets
/// whose separation from every rival is several times z stay valid, within their bound,
/// where the parabola's slack alone made every one ambiguous.
#[test]
fn a_set_spread_across_lobes_keeps_its_targets() {
    let c = lobed();
    let delays: Vec<f64> = [12.98, 13.98, 17.18, 17.39, 23.14, 25.86, 26.16]
        .iter()
        .map(|d| d * 1e-9)
        .collect();
    let coarse = Distant::new(&c, &delays, Offset::Free, (0.0, 100e-9), 0.835e-9, 1e-6)
        .unwrap()
        .slack();
    assert!(coarse > DISTANT_SLACK, "{coarse}");
    let plan = MlPlan::new(&c, &delays, &tested()).unwrap();
    let finer = plan.distant.as_ref().unwrap().slack();
    assert!(finer <= DISTANT_SLACK, "{finer}");
    let tau = 20.2e-9;
    let e = run(&plan, &c, &delays, tau, 400.0, 21);
    assert!(valid(&e) >= 1990, "{} valid", valid(&e));
    for e in e.iter().filter(|e| e.validity.is_valid()) {
        let err = (e.path_m - tau * SPEED_OF_LIGHT).abs();
        assert!(err < 5.0 * e.crlb_path_m.unwrap(), "{e:?}");
    }
}

/// Inside a window that spans a lobe spacing the rate holds too: a target whose side lobe
/// also lies in the window (as the 1 m room's back wall's does at 16 delays over 45 ns) is
/// valid a lobe off, more than 3 m of path, at most at the stated 1e-3 (plus three binomial
/// standard deviations) at every brightness, A = a |u~| / sigma from 4 to 15 across the
/// worst case; and the test keeps the bright ones. Measured the same way at 1e-2, 1e-4 and
/// 1e-5 (100,000 to 3,000,000 pixels a brightness), the worst brightness passed 0.64, 0.88
/// and 0.57 of the rate.
#[test]
fn the_rate_holds_for_a_side_lobe_inside_a_wide_window() {
    let c = lobed();
    let delays: Vec<f64> = (0..16).map(|i| 3e-9 * i as f64).collect();
    let (tau, rate, n) = (40e-9, 1e-3, 100_000);
    let plan = plan_at(&c, &delays, rate);
    let mut work = vec![0.0; plan.scratch_len()];
    let u: Vec<f64> = delays.iter().map(|&s| c.eval(s - tau)).collect();
    let mu = mean(&u);
    let norm = u.iter().map(|v| (v - mu).powi(2)).sum::<f64>().sqrt();
    let limit = rate + 3.0 * (rate * (1.0 - rate) / n as f64).sqrt();
    let mut worst: f64 = 0.0;
    for (i, big_a) in [4.0, 6.0, 8.0, 11.0, 15.0].into_iter().enumerate() {
        let mut rng = pptof_base::rng::Rng::new(60 + i as u64);
        let (mut gross, mut valid) = (0usize, 0usize);
        for _ in 0..n {
            let x: Vec<f64> = delays
                .iter()
                .map(|&s| big_a / norm * c.eval(s - tau) + 5.0 + rng.normal())
                .collect();
            let e = plan.estimate(&x, Some(1.0), &mut work);
            if e.validity.is_valid() {
                valid += 1;
                gross += usize::from((e.path_m - tau * SPEED_OF_LIGHT).abs() > 3.0);
            }
        }
        let passed = gross as f64 / n as f64;
        worst = worst.max(passed);
        assert!(passed <= limit, "A = {big_a}: {passed} a lobe off");
        if big_a >= 15.0 {
            assert!(valid > 9 * n / 10, "A = {big_a}: {valid} valid");
        }
    }
    assert!(
        worst > 0.0,
        "no gross error at any brightness: the case tests nothing"
    );
    eprintln!("worst share valid a lobe off: {worst}");
}
