//! Detection's thresholds at a stated false-alarm rate, and the special functions they
//! need.
//!
//! Under "no signal" the centred samples are noise n~ alone, and the `ml`
//! statistic is g = max over the searched tau of <n~, c^(tau)>, with c^ the centred, unit
//! template. With sigma known, z = n~ / sigma is a standard normal vector in the n = M - 1
//! dimensions orthogonal to the constant (n = M with the offset fixed at zero), and the
//! templates c^(tau) trace a curve of length L on its unit sphere. The tube formula
//! (Hotelling 1939; Knowles and Siegmund 1989) gives
//!
//! P(max_tau <z, c^(tau)> >= u) = L / (2 pi) exp(-u^2 / 2) + (1 - Phi(u)),
//!
//! exact for large u, with L = integral |dc^/dtau| dtau (the plan has it from its table).
//! It is also never above P(chi^2_n >= u^2), since <z, c^> <= |z|. The threshold u solves
//! the smaller of the two = the false-alarm rate P_fa. With sigma estimated from the
//! pixel's own residual, z / |z| is uniform on the sphere and the same formula in the
//! statistic w = g / |n~| reads
//!
//! P(max <z/|z|, c^> >= w) = L / (2 pi) (1 - w^2)^((n - 2) / 2) + I_{1 - w^2}((n - 1) / 2, 1/2) / 2,
//!
//! with I the regularised incomplete beta function; w >= w_fa is then g >= k sigma_hat with
//! sigma_hat^2 = residual / (n - 2), k = w_fa sqrt((n - 2) / (1 - w_fa^2)).

use std::f64::consts::PI;

/// The continued fractions' floor (Lentz's method): a denominator nearer zero than this
/// is taken as this.
const TINY: f64 = 1e-300;

/// `x`, or [`TINY`] where it is nearer zero.
fn off_zero(x: f64) -> f64 {
    if x.abs() < TINY {
        TINY
    } else {
        x
    }
}

/// The standard normal upper tail 1 - Phi(u).
pub fn normal_tail(u: f64) -> f64 {
    0.5 * erfc(u / std::f64::consts::SQRT_2)
}

/// erfc by its continued fraction above 2 and the series of erf below (relative error
/// below 1e-13 on the range used here).
fn erfc(x: f64) -> f64 {
    if x < 0.0 {
        return 2.0 - erfc(-x);
    }
    if x < 2.0 {
        // erf x = 2/sqrt(pi) sum (-1)^n x^(2n+1) / (n! (2n+1)).
        let (mut term, mut sum, x2) = (x, x, x * x);
        for n in 1..60 {
            term *= -x2 / n as f64;
            let add = term / (2 * n + 1) as f64;
            sum += add;
            if add.abs() < 1e-17 * sum.abs() {
                break;
            }
        }
        return 1.0 - 2.0 / PI.sqrt() * sum;
    }
    // Lentz's method for erfc x = exp(-x^2)/sqrt(pi) * 1/(x + 1/2/(x + 1/(x + 3/2/(x + ...)))).
    let (mut f, mut c, mut d) = (x, x, 0.0);
    for n in 1..300 {
        let a = n as f64 * 0.5;
        d = x + a * d;
        d = off_zero(d);
        c = x + a / c;
        c = off_zero(c);
        d = 1.0 / d;
        let delta = c * d;
        f *= delta;
        if (delta - 1.0).abs() < 1e-16 {
            break;
        }
    }
    (-x * x).exp() / (PI.sqrt() * f)
}

/// ln Gamma(x) for x > 0 (Lanczos, g = 7, 9 terms: 1e-15 relative).
fn ln_gamma(x: f64) -> f64 {
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        return (PI / (PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + 7.5;
    for (i, &c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// The chi-square upper tail P(chi^2_n >= x): the regularised upper incomplete gamma
/// Q(n/2, x/2), by its series below a + 1 and its continued fraction above.
pub fn chi2_tail(n: usize, x: f64) -> f64 {
    let (a, x) = (n as f64 * 0.5, x * 0.5);
    if x <= 0.0 {
        return 1.0;
    }
    let lead = (a * x.ln() - x - ln_gamma(a)).exp();
    if x < a + 1.0 {
        let (mut term, mut sum, mut ap) = (1.0 / a, 1.0 / a, a);
        for _ in 0..1000 {
            ap += 1.0;
            term *= x / ap;
            sum += term;
            if term.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        (1.0 - sum * lead).max(0.0)
    } else {
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / TINY;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..1000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            d = off_zero(d);
            c = b + an / c;
            c = off_zero(c);
            d = 1.0 / d;
            let delta = d * c;
            h *= delta;
            if (delta - 1.0).abs() < 1e-16 {
                break;
            }
        }
        lead * h
    }
}

/// The regularised incomplete beta I_x(a, b), by its continued fraction (Numerical
/// Recipes' betacf, on the side where it converges fast).
pub fn incomplete_beta(x: f64, a: f64, b: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let lead =
        (ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln()).exp();
    if x < (a + 1.0) / (a + b + 2.0) {
        lead * beta_cf(x, a, b) / a
    } else {
        1.0 - lead * beta_cf(1.0 - x, b, a) / b
    }
}

fn beta_cf(x: f64, a: f64, b: f64) -> f64 {
    let (qab, qap, qam) = (a + b, a + 1.0, a - 1.0);
    let mut c = 1.0;
    let mut d = 1.0 - qab * x / qap;
    d = off_zero(d);
    d = 1.0 / d;
    let mut h = d;
    for m in 1..1000 {
        let m = m as f64;
        let m2 = 2.0 * m;
        let aa = m * (b - m) * x / ((qam + m2) * (a + m2));
        d = 1.0 + aa * d;
        d = off_zero(d);
        c = 1.0 + aa / c;
        c = off_zero(c);
        d = 1.0 / d;
        h *= d * c;
        let aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
        d = 1.0 + aa * d;
        d = off_zero(d);
        c = 1.0 + aa / c;
        c = off_zero(c);
        d = 1.0 / d;
        let delta = d * c;
        h *= delta;
        if (delta - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

/// The x with P(chi^2_n >= x) = p (bisection on the tail, to 1e-12 relative).
pub fn chi2_quantile(n: usize, p: f64) -> f64 {
    let p = if p.is_nan() {
        1e-4
    } else {
        p.clamp(1e-300, 1.0)
    };
    let hi = 100.0 * n as f64 + 2000.0;
    let t = bisect(-30.0, hi.ln(), |t| chi2_tail(n, t.exp()) > p);
    t.exp()
}

/// The false-alarm probability of the known-noise test g >= u sigma for templates tracing
/// a curve of length `length` (radians) in `n` dimensions (module comment).
pub fn false_alarm_known(u: f64, length: f64, n: usize) -> f64 {
    let tube = length / (2.0 * PI) * (-0.5 * u * u).exp() + normal_tail(u);
    tube.min(chi2_tail(n, u * u)).min(1.0)
}

/// The false-alarm probability of the residual test g / |m~| >= w (module comment).
pub fn false_alarm_residual(w: f64, length: f64, n: usize) -> f64 {
    if w >= 1.0 {
        return 0.0;
    }
    false_alarm_residual_at(1.0 - w * w, length, n)
}

/// [`false_alarm_residual`] at x = 1 - w^2, which keeps its precision where w is 1 to
/// double precision.
pub fn false_alarm_residual_at(x: f64, length: f64, n: usize) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let nf = n as f64;
    let tube = length / (2.0 * PI) * x.powf(0.5 * (nf - 2.0))
        + 0.5 * incomplete_beta(x, 0.5 * (nf - 1.0), 0.5);
    tube.min(1.0)
}

/// The threshold u (in units of sigma) at which [`false_alarm_known`] equals `p_fa`.
pub fn known_threshold(p_fa: f64, length: f64, n: usize) -> f64 {
    bisect(0.0, 40.0, |u| false_alarm_known(u, length, n) > p_fa)
}

/// The threshold on w = g / |m~| at which [`false_alarm_residual`] equals `p_fa`, with
/// 1 - w^2 beside it (found by bisection on its logarithm: near w = 1 it carries the
/// precision w cannot); None with fewer than three dimensions (no residual is left to
/// estimate sigma from).
pub fn residual_threshold(p_fa: f64, length: f64, n: usize) -> Option<(f64, f64)> {
    (n >= 3).then(|| {
        let above = |t: f64| false_alarm_residual_at(t.exp(), length, n) <= p_fa;
        // above(t) is true for very small 1 - w^2 (w near 1) and false at t = 0 (w = 0).
        let t = bisect(-700.0, 0.0, above);
        let x = t.exp();
        ((1.0 - x).max(0.0).sqrt(), x)
    })
}

/// The point in [lo, hi] where `above` turns false (it is true at lo), to 1e-12.
pub(crate) fn bisect(mut lo: f64, mut hi: f64, above: impl Fn(f64) -> bool) -> f64 {
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if above(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-12 {
            break;
        }
    }
    hi
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn special_functions_match_tabulated_values() {
        // 1 - Phi: 1.5865525393145707e-1 at 1, 1.3498980316300946e-3 at 3, 2.866515718791939e-7
        // at 5, 7.61985302416047e-24 at 10.
        for (u, want) in [
            (0.0, 0.5),
            (1.0, 1.586_552_539_314_570_7e-1),
            (3.0, 1.349_898_031_630_094_6e-3),
            (5.0, 2.866_515_718_791_939e-7),
            (10.0, 7.619_853_024_160_47e-24),
        ] {
            let got = normal_tail(u);
            assert!((got / want - 1.0).abs() < 1e-10, "{u}: {got} vs {want}");
        }
        // chi^2 tails: n = 1 is 2 (1 - Phi(sqrt x)); n = 2 is exp(-x / 2); n = 15 at its
        // 99.9th percentile 37.697.
        for x in [0.5, 4.0, 30.0] {
            let one = chi2_tail(1, x) / (2.0 * normal_tail(x.sqrt()));
            assert!((one - 1.0).abs() < 1e-10, "{x}: {one}");
            let two = chi2_tail(2, x) / (-0.5 * x).exp();
            assert!((two - 1.0).abs() < 1e-10, "{x}: {two}");
        }
        assert!((chi2_tail(15, 37.697_3) - 1e-3).abs() < 1e-7);
        // Quantiles: chi^2_13 at 1 - 1e-4 is 41.06, chi^2_1 at 1 - 0.05 is 3.8415.
        assert!(
            (chi2_quantile(13, 1e-4) - 41.0).abs() < 0.2,
            "{}",
            chi2_quantile(13, 1e-4)
        );
        assert!((chi2_quantile(1, 0.05) - 3.841_46).abs() < 1e-4);
        for (n, p) in [(1, 1e-6), (13, 1e-4), (61, 1e-3)] {
            assert!((chi2_tail(n, chi2_quantile(n, p)) / p - 1.0).abs() < 1e-6);
        }
        // I_x(a, 1) = x^a; I_x(1/2, 1/2) = 2/pi asin sqrt x.
        for x in [0.1, 0.5, 0.93] {
            assert!((incomplete_beta(x, 2.5, 1.0) - x.powf(2.5)).abs() < 1e-12);
            let arc = 2.0 / PI * x.sqrt().asin();
            assert!((incomplete_beta(x, 0.5, 0.5) - arc).abs() < 1e-12);
        }
    }

    #[test]
    fn thresholds_invert_their_false_alarm_rates() {
        for (length, n) in [(0.0, 3), (2.0, 3), (8.0, 15), (40.0, 31)] {
            for p in [1e-3, 1e-6, 1e-9] {
                let u = known_threshold(p, length, n);
                let back = false_alarm_known(u, length, n);
                assert!((back / p - 1.0).abs() < 1e-4, "{length} {n} {p}: {back}");
                let (w, x) = residual_threshold(p, length, n).unwrap();
                assert!((1.0 - w * w - x).abs() <= 1e-12);
                let back = false_alarm_residual_at(x, length, n);
                assert!((back / p - 1.0).abs() < 1e-4, "{length} {n} {p}: {back}");
            }
        }
        assert_eq!(residual_threshold(1e-6, 3.0, 2), None);
        // A longer curve means more chances: a higher threshold.
        assert!(known_threshold(1e-6, 20.0, 15) > known_threshold(1e-6, 2.0, 15));
    }

    /// The tube formula against brute force: noise through a curve of templates on the
    /// sphere (a great circle's arc of length L in 15 dimensions, where the formula is
    /// exact), the maximum counted above thresholds set for 1e-2 and 1e-3.
    #[test]
    fn the_tube_formula_predicts_the_false_alarms_of_an_arc() {
        let mut rng = pptof_base::rng::Rng::new(5);
        let (n, length, points) = (15usize, 3.0f64, 600usize);
        for p in [1e-2, 1e-3] {
            let u = known_threshold(p, length, n);
            let (w, _) = residual_threshold(p, length, n).unwrap();
            let trials = 200_000;
            let (mut hits_u, mut hits_w) = (0usize, 0usize);
            let mut z = vec![0.0; n];
            for _ in 0..trials {
                z.iter_mut().for_each(|v| *v = rng.normal());
                // On the arc c(t) = cos t e1 + sin t e2, <z, c> peaks at the angle of
                // (z1, z2), clipped to [0, L].
                let best = (0..=points)
                    .map(|k| {
                        let t = length * k as f64 / points as f64;
                        z[0] * t.cos() + z[1] * t.sin()
                    })
                    .fold(f64::NEG_INFINITY, f64::max);
                let norm = z.iter().map(|v| v * v).sum::<f64>().sqrt();
                hits_u += (best >= u) as usize;
                hits_w += (best / norm >= w) as usize;
            }
            for hits in [hits_u, hits_w] {
                let rate = hits as f64 / trials as f64;
                let sd = (p / trials as f64).sqrt();
                assert!((rate - p).abs() < 4.0 * sd, "{p}: measured {rate}");
            }
        }
    }
}
