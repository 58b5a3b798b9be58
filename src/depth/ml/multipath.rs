//! The multipath bound: the direct return's path where later, weaker returns may hide
//! inside the main lobe (a floor or wall bounce).
//!
//! A second return Delta later at w times the direct one's strength (w <= 1: a bounce is
//! weaker than the path it leaves) biases the one-echo estimate by delta = w Delta /
//! (1 + w) (its centroid), which no shape test sees at ordinary SNR: for Delta well
//! inside the lobe the mixture is, to second order in Delta, one echo at the centroid
//! tau_bar plus (beta / 2) u'' with beta = w Delta^2 / (1 + w)^2, the returns' spread
//! about their centroid (eq. 12 with K = 2, expanded). The same holds for any number of
//! later returns (beta their variance about the centroid). And delta^2 = w beta <= beta:
//! the bias is at most the square root of the spread, which the samples do measure.
//!
//! **Per valid pixel.** beta^ = 2 <m~, e''> / (a^ r), with e'' the unit part of u''(tau^)
//! orthogonal to 1, u and u' (so neither the offset, the gain nor the delay leaks into
//! it) and r = |P_perp u''|; its noise is 2 sigma / (a^ r). With beta_max = beta^ + z
//! times that (z from the stated rate: beta is at most beta_max at 1 - rate) the bias
//! lies in [0, sqrt(beta_max)] (0 where beta_max <= 0). The pixel keeps its one-echo
//! path (moving it by a bias that may be zero would spoil the pixels without a second
//! return) and its bound widens so that three of them reach across the interval:
//! sqrt(crlb^2 + c^2 beta_max / 9). Where the spread is significant (beta^ above z times
//! its noise) the pixel counts as resolved: a later return was seen. A widened bound
//! beyond a guess uniform over the window makes the pixel "no signal" (code 1), as any
//! such bound does.
//!
//! The price is paid on every pixel, multipath or not: where no second return exists,
//! beta_max is z times the spread's noise, so the bound grows with the square root of the
//! CRLB instead of the CRLB itself, and the spread is poorly measured where the delays
//! sample the lobe's curvature sparsely (docs/depth.md, **Multipath**, gives the cost).
//! It is off unless asked for (`pptof depth --multipath bound`).

use super::MlPlan;
use crate::depth::detection::{bisect, normal_tail};
use crate::depth::estimate::{Offset, PixelEstimate, Validity};
use crate::depth::reference::ReferenceCurve;
use pptof_base::units::SPEED_OF_LIGHT;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The spread's direction and size on the plan's fine grid.
#[derive(Debug)]
pub(super) struct Multipath {
    m: usize,
    /// Per fine point, e'' (M values).
    e2: Vec<f64>,
    /// Per fine point, r = |P_perp u''| (0 where u'' lies in the span of 1, u, u').
    r: Vec<f64>,
    /// The one-sided quantile of the stated rate.
    z: f64,
    /// Pixels bounded and resolved since [`MlPlan::take_multipath_counts`] last read them.
    counts: [AtomicUsize; 2],
}

impl Clone for Multipath {
    /// A copy of the table; its counts start at zero.
    fn clone(&self) -> Self {
        Multipath {
            m: self.m,
            e2: self.e2.clone(),
            r: self.r.clone(),
            z: self.z,
            counts: Default::default(),
        }
    }
}

impl Multipath {
    /// The table for `delays` against `reference` on the fine grid (first `tau0`, `step`,
    /// `n` points), at a rate `rate` of a pixel's spread exceeding its beta_max.
    pub(super) fn new(
        reference: &ReferenceCurve,
        delays: &[f64],
        offset: Offset,
        (tau0, step, n): (f64, f64, usize),
        rate: f64,
    ) -> Multipath {
        let m = delays.len();
        let mut e2 = vec![0.0; n * m];
        let mut r = vec![0.0; n];
        let h = 0.5 * reference.min_spacing();
        let mut basis: Vec<Vec<f64>> = Vec::with_capacity(3);
        let mut w = vec![0.0; m];
        for j in 0..n {
            let tau = tau0 + j as f64 * step;
            basis.clear();
            if offset == Offset::Free {
                basis.push(vec![1.0 / (m as f64).sqrt(); m]);
            }
            let u: Vec<f64> = delays.iter().map(|&s| reference.eval(s - tau)).collect();
            let du: Vec<f64> = delays
                .iter()
                .map(|&s| -reference.eval2(s - tau).1)
                .collect();
            for v in [u, du] {
                if let Some(unit) = orthonormal(&basis, v) {
                    basis.push(unit);
                }
            }
            // u'' by a central difference of the spline's slope (its second derivative
            // is continuous).
            for (x, &s) in w.iter_mut().zip(delays) {
                let (p, q) = (
                    reference.eval2(s - tau + h).1,
                    reference.eval2(s - tau - h).1,
                );
                *x = (p - q) / (2.0 * h);
            }
            let mut res = w.clone();
            project_out(&basis, &mut res);
            let norm = res.iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm > 1e-9 * w.iter().map(|v| v * v).sum::<f64>().sqrt() && norm.is_finite() {
                r[j] = norm;
                for (e, v) in e2[j * m..(j + 1) * m].iter_mut().zip(&res) {
                    *e = v / norm;
                }
            }
        }
        Multipath {
            m,
            e2,
            r,
            z: {
                let p = if rate.is_nan() {
                    1e-3
                } else {
                    rate.clamp(1e-300, 0.5)
                };
                bisect(0.0, 40.0, |z| normal_tail(z) > p)
            },
            counts: Default::default(),
        }
    }

    /// The pixel's spread about its centroid and that spread's standard deviation (s^2),
    /// for samples `m` less `mu` at fine point `j` with gain `a` and noise `sigma`; None
    /// where the spread is not measurable there. Allocates nothing (the depth stage's
    /// workers run it per pixel).
    fn spread(&self, m: &[f64], mu: f64, j: usize, a: f64, sigma: f64) -> Option<(f64, f64)> {
        let r = self.r[j];
        if !(r > 0.0 && a > 0.0) {
            return None;
        }
        let e = &self.e2[j * self.m..(j + 1) * self.m];
        let dot: f64 = m.iter().zip(e).map(|(x, e)| (x - mu) * e).sum();
        Some((2.0 * dot / (a * r), 2.0 * sigma / (a * r)))
    }
}

/// `v` less its parts along the orthonormal `basis`, normalised; None if nothing is left.
fn orthonormal(basis: &[Vec<f64>], mut v: Vec<f64>) -> Option<Vec<f64>> {
    project_out(basis, &mut v);
    let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    (n > 0.0 && n.is_finite()).then(|| v.iter().map(|x| x / n).collect())
}

fn project_out(basis: &[Vec<f64>], v: &mut [f64]) {
    for b in basis {
        let d: f64 = v.iter().zip(b).map(|(x, y)| x * y).sum();
        for (x, y) in v.iter_mut().zip(b) {
            *x -= d * y;
        }
    }
}

/// What the multipath bound did to one pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MultipathOutcome {
    /// Not applied (no bound asked for, the pixel not valid, or no known sigma).
    None,
    /// Applied; no spread beyond its noise.
    Bounded,
    /// Applied; a spread beyond its noise: a later return seen, the direct one placed.
    Resolved,
    /// Applied, and the widened bound exceeds a guess uniform over the window: the pixel
    /// is now "no signal", as any pixel with such a bound.
    Uninformative,
}

impl MlPlan {
    /// Apply the multipath bound (module comment) to a valid estimate `est` of samples
    /// `m` with noise `sigma`, counting the outcome for [`MlPlan::take_multipath_counts`].
    pub fn multipath_bound(
        &self,
        m: &[f64],
        sigma: Option<f64>,
        est: &mut PixelEstimate,
    ) -> MultipathOutcome {
        let outcome = self.multipath_bound_uncounted(m, sigma, est);
        self.count_multipath(
            (outcome == MultipathOutcome::Bounded) as usize,
            (outcome == MultipathOutcome::Resolved) as usize,
        );
        outcome
    }

    /// Add pixels bounded and resolved to the counts (a block's, tallied by its caller, so
    /// threads do not contend for the counters per pixel).
    pub(crate) fn count_multipath(&self, bounded: usize, resolved: usize) {
        if let (Some(mp), true) = (&self.multipath, bounded + resolved > 0) {
            mp.counts[0].fetch_add(bounded, Ordering::Relaxed);
            mp.counts[1].fetch_add(resolved, Ordering::Relaxed);
        }
    }

    /// [`MlPlan::multipath_bound`] without counting.
    pub(crate) fn multipath_bound_uncounted(
        &self,
        m: &[f64],
        sigma: Option<f64>,
        est: &mut PixelEstimate,
    ) -> MultipathOutcome {
        let (Some(mp), Some(s), Some(crlb)) = (&self.multipath, sigma, est.crlb_path_m) else {
            return MultipathOutcome::None;
        };
        if est.validity != Validity::Valid {
            return MultipathOutcome::None;
        }
        let tau = est.path_m / SPEED_OF_LIGHT;
        let j = ((tau - self.tau0) / self.step).round();
        if j.is_nan() || j < 0.0 {
            return MultipathOutcome::None;
        }
        let j = (j as usize).min(self.n_fine - 1);
        let mu = match self.offset {
            Offset::Free => m.iter().sum::<f64>() / m.len() as f64,
            Offset::Zero => 0.0,
        };
        let Some((beta, sd)) = mp.spread(m, mu, j, est.amplitude, s) else {
            return MultipathOutcome::None;
        };
        let beta_max = (beta + mp.z * sd).max(0.0);
        // The bias lies in [0, sqrt(beta_max)]: three bounds reach across all of it.
        let c2 = SPEED_OF_LIGHT * SPEED_OF_LIGHT;
        let bound = (crlb * crlb + beta_max * c2 / 9.0).sqrt();
        if bound.is_nan() || bound > self.uninformative_m {
            *est = PixelEstimate::invalid(Validity::NoSignal);
            return MultipathOutcome::Uninformative;
        }
        est.crlb_path_m = Some(bound);
        if beta > mp.z * sd {
            MultipathOutcome::Resolved
        } else {
            MultipathOutcome::Bounded
        }
    }

    /// How many valid pixels the multipath bound bounded and resolved since the last
    /// call (a frame's counts when called after each frame); None without the bound.
    pub fn take_multipath_counts(&self) -> Option<(usize, usize)> {
        let mp = self.multipath.as_ref()?;
        Some((
            mp.counts[0].swap(0, Ordering::Relaxed),
            mp.counts[1].swap(0, Ordering::Relaxed),
        ))
    }

    /// Whether the plan applies the multipath bound.
    pub fn has_multipath_bound(&self) -> bool {
        self.multipath.is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::depth::ml::MlParams;

    /// Two returns 1.5 ns apart, the second at half the strength, on a Gaussian lobe of
    /// 3 ns sampled by 16 delays 0.5 ns apart at a very high SNR: the spread is measured
    /// (beta = w Delta^2 / (1 + w)^2 to the expansion's accuracy), the pixel resolved, and
    /// the widened bound covers the bias (w Delta / (1 + w) = 0.5 ns of delay) where the
    /// CRLB is far below it. One return: bounded, not resolved, the estimate unmoved.
    #[test]
    fn a_second_return_is_measured_and_covered() {
        let c =
            ReferenceCurve::from_fn(-30e-9, 30e-9, 6001, |x| (-(x / 3e-9).powi(2)).exp()).unwrap();
        let delays: Vec<f64> = (0..16).map(|i| i as f64 * 0.5e-9).collect();
        let params = MlParams {
            multipath_rate: Some(1e-3),
            ..MlParams::default()
        };
        let plan = MlPlan::new(&c, &delays, &params).unwrap();
        let bare = MlPlan::new(&c, &delays, &MlParams::default()).unwrap();
        let mut scratch = vec![0.0; plan.scratch_len()];
        let (tau, w, dt) = (3.0e-9, 0.5, 1.5e-9);
        let sigma = 1e-4;
        let two: Vec<f64> = delays
            .iter()
            .map(|&s| 100.0 * (c.eval(s - tau) + w * c.eval(s - tau - dt)) + 7.0)
            .collect();
        let one: Vec<f64> = delays
            .iter()
            .map(|&s| 100.0 * c.eval(s - tau) + 7.0)
            .collect();
        let mut est = bare.estimate(&two, Some(sigma), &mut scratch);
        let crlb = est.crlb_path_m.unwrap();
        let bias = est.path_m - tau * SPEED_OF_LIGHT;
        let expected_bias = w * dt / (1.0 + w) * SPEED_OF_LIGHT;
        assert!(
            (bias / expected_bias - 1.0).abs() < 0.1,
            "{bias} {expected_bias}"
        );
        assert!(
            bias > 100.0 * crlb,
            "the CRLB cannot cover it: {bias} {crlb}"
        );
        let outcome = plan.multipath_bound(&two, Some(sigma), &mut est);
        assert_eq!(outcome, MultipathOutcome::Resolved);
        let bound = est.crlb_path_m.unwrap();
        assert!(3.0 * bound >= bias && bound < 2.0 * bias, "{bound} {bias}");
        let mut single = bare.estimate(&one, Some(sigma), &mut scratch);
        let path = single.path_m;
        assert_eq!(
            plan.multipath_bound(&one, Some(sigma), &mut single),
            MultipathOutcome::Bounded
        );
        assert_eq!(single.path_m, path);
        assert!(single.crlb_path_m.unwrap() < 0.1 * bound, "{single:?}");
        assert_eq!(plan.take_multipath_counts(), Some((1, 1)));
        assert_eq!(plan.take_multipath_counts(), Some((0, 0)));
        assert_eq!(bare.take_multipath_counts(), None);
    }
}
