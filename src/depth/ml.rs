//! The maximum-likelihood delay under unknown gain and offset: the default estimator.
//!
//! Model (the forward model's contract, docs/forward-model.md): m_i = a C(s_i - tau) + b +
//! n_i with white Gaussian n_i, a > 0. For fixed tau the best a and b are a linear least
//! squares fit, and the likelihood profile is
//!
//! J(tau) = |m~|^2 - g(tau)^2,   g(tau) = <m~, c^(tau)>,
//!
//! where m~ = m - mean(m), u_i(tau) = C(s_i - tau), u~ = u - mean(u) and c^ = u~ / |u~|
//! (with b = 0: m~ = m and c^ = u / |u|). So the ML delay maximises g with g > 0 (a > 0).
//! This is the paper's matched filter (eq. 18) with the template centred and normalised:
//! the raw inner product of eq. 18 is biased wherever |u(tau)| varies with tau.
//!
//! The templates c^ and their derivatives dc^/dtau depend on tau only, so [`MlPlan::new`]
//! tabulates them on a fine tau grid once (step: the reference's main-lobe width / 1024).
//! Per pixel: a coarse search of g every lobe/8, bisection of g' = <m~, dc^/dtau> on the
//! fine grid, and the exact maximum of the cubic Hermite interpolant of g (from g and g' at
//! the two bracketing grid points) by solving its quadratic derivative. The interpolation
//! error of g is O(step^4 g''''), many orders below the noise even at 100 dB SNR, so the
//! estimate is the continuous ML delay, not a grid point.
//!
//! The Cramér–Rao bound is tabulated too: var(tau) >= sigma^2 / (a^2 h(tau)) with
//! h = |P_perp u'|^2 ([`crate::depth::crlb`]).

use super::estimate::{Offset, PixelEstimate, Validity};
use super::reference::ReferenceCurve;
use hw_sim::units::SPEED_OF_LIGHT;

/// Tuning of the `ml` estimator.
#[derive(Debug, Clone, PartialEq)]
pub struct MlParams {
    /// Whether b is estimated.
    pub offset: Offset,
    /// Coarse search points per main-lobe width of the reference. 8 keeps every coarse
    /// step inside the half-width of g's main peak.
    pub coarse_per_lobe: f64,
    /// Fine grid points per main-lobe width (Hermite refinement between them).
    pub fine_per_lobe: f64,
    /// A pixel is "no signal" when g / sigma is below this (sigma known or estimated).
    pub min_snr: f64,
    /// Upper bound on the fine grid size (memory: 2 M f64 per point).
    pub max_fine_points: usize,
}

impl Default for MlParams {
    fn default() -> Self {
        MlParams {
            offset: Offset::Free,
            coarse_per_lobe: 8.0,
            fine_per_lobe: 1024.0,
            min_snr: 3.0,
            max_fine_points: 1 << 18,
        }
    }
}

/// Why a plan cannot be made for a delay set and reference.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PlanError {
    #[error("the delay set has {0} delays; with {1} unknowns at least {1} are needed")]
    TooFewDelays(usize, usize),
    #[error("delay {0} s is not finite")]
    BadDelay(f64),
    #[error(
        "the reference covers lags {lo:e}..{hi:e} s, too short for the swept delays {smin:e}..{smax:e} s: \
         no delay tau keeps every s - tau inside it"
    )]
    ReferenceTooShort {
        lo: f64,
        hi: f64,
        smin: f64,
        smax: f64,
    },
}

/// Precomputed templates for one delay set and reference.
#[derive(Debug, Clone)]
pub struct MlPlan {
    m: usize,
    offset: Offset,
    min_snr: f64,
    /// First fine-grid delay and step, seconds.
    tau0: f64,
    step: f64,
    n_fine: usize,
    coarse: usize,
    /// c^ and dc^/dtau (per second) per fine point, M each, row-major.
    chat: Vec<f64>,
    dchat: Vec<f64>,
    /// |u~| (or |u|), mean(u) and h = |P_perp u'|^2 per fine point.
    norm: Vec<f64>,
    mean_u: Vec<f64>,
    info: Vec<f64>,
    /// Delays tau for which the correlation peak lies inside the swept window.
    inside: (f64, f64),
    /// Path spread of a guess uniform over the swept window, (s_max - s_min) c / sqrt 12.
    uninformative_m: f64,
}

impl MlPlan {
    /// Tabulate the templates for `delays` (seconds) against `reference`.
    pub fn new(
        reference: &ReferenceCurve,
        delays: &[f64],
        params: &MlParams,
    ) -> Result<MlPlan, PlanError> {
        let m = delays.len();
        let p = params.offset.unknowns();
        if m < p {
            return Err(PlanError::TooFewDelays(m, p));
        }
        if let Some(&d) = delays.iter().find(|d| !d.is_finite()) {
            return Err(PlanError::BadDelay(d));
        }
        let smin = delays.iter().copied().fold(f64::INFINITY, f64::min);
        let smax = delays.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = reference.domain();
        let lobe = reference.main_lobe_width();
        let peak = reference.peak_lag();
        // tau for which the peak s = tau + peak is inside [smin, smax], plus half a lobe on
        // each side so a peak just outside is seen as such.
        let inside = (smin - peak, smax - peak);
        let want = (inside.0 - 0.5 * lobe, inside.1 + 0.5 * lobe);
        // Every s_i - tau must stay in the reference's domain.
        let feasible = (smax - hi, smin - lo);
        let range = (want.0.max(feasible.0), want.1.min(feasible.1));
        if range.1.is_nan() || range.0.is_nan() || range.1 <= range.0 {
            return Err(PlanError::ReferenceTooShort { lo, hi, smin, smax });
        }
        let mut step = lobe / params.fine_per_lobe;
        while (range.1 - range.0) / step > params.max_fine_points as f64 {
            step *= 2.0;
        }
        let n_fine = ((range.1 - range.0) / step).floor() as usize + 1;
        let coarse = ((lobe / params.coarse_per_lobe) / step).floor().max(1.0) as usize;
        let mut plan = MlPlan {
            m,
            offset: params.offset,
            min_snr: params.min_snr,
            tau0: range.0,
            step,
            n_fine,
            coarse,
            chat: vec![0.0; n_fine * m],
            dchat: vec![0.0; n_fine * m],
            norm: vec![0.0; n_fine],
            mean_u: vec![0.0; n_fine],
            info: vec![0.0; n_fine],
            inside,
            uninformative_m: (smax - smin) * SPEED_OF_LIGHT / 12f64.sqrt(),
        };
        let mut u = vec![0.0; m];
        let mut du = vec![0.0; m];
        for j in 0..n_fine {
            let tau = plan.tau0 + j as f64 * step;
            for (i, &s) in delays.iter().enumerate() {
                let (c, dc) = reference.eval2(s - tau);
                u[i] = c;
                du[i] = -dc; // d/dtau of C(s - tau)
            }
            let (mu, mdu) = match params.offset {
                Offset::Free => (mean(&u), mean(&du)),
                Offset::Zero => (0.0, 0.0),
            };
            let n = u.iter().map(|v| (v - mu).powi(2)).sum::<f64>().sqrt();
            plan.norm[j] = n;
            plan.mean_u[j] = mean(&u);
            if n == 0.0 {
                continue;
            }
            let row = j * m;
            let proj: f64 = (0..m).map(|i| (u[i] - mu) / n * (du[i] - mdu)).sum();
            let mut dd = 0.0;
            for i in 0..m {
                let c = (u[i] - mu) / n;
                let d = du[i] - mdu;
                plan.chat[row + i] = c;
                plan.dchat[row + i] = (d - c * proj) / n;
                dd += d * d;
            }
            plan.info[j] = (dd - proj * proj).max(0.0);
        }
        Ok(plan)
    }

    /// Number of delays M.
    pub fn delays(&self) -> usize {
        self.m
    }

    /// The range of tau searched, seconds.
    pub fn search_range(&self) -> (f64, f64) {
        (self.tau0, self.tau0 + (self.n_fine - 1) as f64 * self.step)
    }

    /// g and g' at fine point j for the centred measurement `mt`.
    #[inline]
    fn g(&self, mt: &[f64], j: usize) -> f64 {
        let row = &self.chat[j * self.m..(j + 1) * self.m];
        mt.iter().zip(row).map(|(a, b)| a * b).sum()
    }

    #[inline]
    fn dg(&self, mt: &[f64], j: usize) -> f64 {
        let row = &self.dchat[j * self.m..(j + 1) * self.m];
        mt.iter().zip(row).map(|(a, b)| a * b).sum()
    }

    /// Estimate one pixel from its M samples `m` (the plan's delay order). `sigma` is the
    /// noise standard deviation if known; otherwise it is estimated from the residual when
    /// M exceeds the number of unknowns. `scratch` holds at least M values.
    pub fn estimate(&self, m: &[f64], sigma: Option<f64>, scratch: &mut [f64]) -> PixelEstimate {
        debug_assert_eq!(m.len(), self.m);
        if m.iter().any(|v| !v.is_finite()) {
            return PixelEstimate::invalid(Validity::NanInput);
        }
        let mt = &mut scratch[..self.m];
        let mean_m = match self.offset {
            Offset::Free => mean(m),
            Offset::Zero => 0.0,
        };
        for (t, &v) in mt.iter_mut().zip(m) {
            *t = v - mean_m;
        }
        let energy: f64 = mt.iter().map(|v| v * v).sum();
        if energy == 0.0 {
            return PixelEstimate::invalid(Validity::NoSignal);
        }
        // Coarse search for the global maximum of g.
        let last = self.n_fine - 1;
        let (mut best, mut best_g) = (0, f64::NEG_INFINITY);
        let mut j = 0;
        loop {
            let g = self.g(mt, j);
            if g > best_g {
                best_g = g;
                best = j;
            }
            if j == last {
                break;
            }
            j = (j + self.coarse).min(last);
        }
        if best_g <= 0.0 {
            return PixelEstimate::invalid(Validity::NoSignal);
        }
        // Bracket a + to - sign change of g' around the coarse maximum.
        let mut lo = best.saturating_sub(self.coarse);
        let mut hi = (best + self.coarse).min(last);
        let mut d_lo = self.dg(mt, lo);
        let mut d_hi = self.dg(mt, hi);
        let mut widen = 0;
        while (d_lo < 0.0 && lo > 0) || (d_hi > 0.0 && hi < last) {
            if widen == 4 {
                return PixelEstimate::invalid(Validity::NotConverged);
            }
            widen += 1;
            if d_lo < 0.0 && lo > 0 {
                lo = lo.saturating_sub(self.coarse);
                d_lo = self.dg(mt, lo);
            }
            if d_hi > 0.0 && hi < last {
                hi = (hi + self.coarse).min(last);
                d_hi = self.dg(mt, hi);
            }
        }
        // At an end of the search range with g still rising: the peak is outside.
        if d_lo < 0.0 || d_hi > 0.0 {
            let j = if d_lo < 0.0 { lo } else { hi };
            return self.finish(
                mt,
                energy,
                mean_m,
                j,
                0.0,
                sigma,
                Validity::PeakOutsideWindow,
            );
        }
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            let d = self.dg(mt, mid);
            if d >= 0.0 {
                lo = mid;
                d_lo = d;
            } else {
                hi = mid;
                d_hi = d;
            }
        }
        let t = hermite_argmax(
            self.g(mt, lo),
            self.g(mt, hi),
            d_lo * self.step,
            d_hi * self.step,
        );
        self.finish(mt, energy, mean_m, lo, t, sigma, Validity::Valid)
    }

    /// Gain, offset, bound and checks at tau = tau0 + (j + t) step.
    #[allow(clippy::too_many_arguments)]
    fn finish(
        &self,
        mt: &[f64],
        energy: f64,
        mean_m: f64,
        j: usize,
        t: f64,
        sigma: Option<f64>,
        mut validity: Validity,
    ) -> PixelEstimate {
        let k = (j + 1).min(self.n_fine - 1);
        let lerp = |v: &[f64]| v[j] + t * (v[k] - v[j]);
        let (g0, g1) = (self.g(mt, j), self.g(mt, k));
        let (d0, d1) = (self.dg(mt, j) * self.step, self.dg(mt, k) * self.step);
        let g = hermite(g0, g1, d0, d1, t);
        let tau = self.tau0 + (j as f64 + t) * self.step;
        let norm = lerp(&self.norm);
        if !(g > 0.0 && norm > 0.0) {
            return PixelEstimate::invalid(Validity::NoSignal);
        }
        let a = g / norm;
        let b = match self.offset {
            Offset::Free => mean_m - a * lerp(&self.mean_u),
            Offset::Zero => 0.0,
        };
        let dof = self.m - self.offset.unknowns();
        let sigma =
            sigma.or_else(|| (dof > 0).then(|| ((energy - g * g).max(0.0) / dof as f64).sqrt()));
        if let Some(s) = sigma {
            if g < self.min_snr * s {
                return PixelEstimate::invalid(Validity::NoSignal);
            }
        }
        if validity == Validity::Valid && (tau < self.inside.0 || tau > self.inside.1) {
            validity = Validity::PeakOutsideWindow;
        }
        if !matches!(validity, Validity::Valid | Validity::PeakOutsideWindow) {
            return PixelEstimate {
                path_m: 0.0,
                amplitude: a,
                offset: b,
                crlb_path_m: None,
                validity,
            };
        }
        let info = lerp(&self.info);
        let crlb = sigma
            .map(|s| s / (a * info.sqrt()) * SPEED_OF_LIGHT)
            .filter(|c| c.is_finite());
        // A bound wider than a guess spread uniformly over the window says the samples do
        // not determine the delay: no usable signal.
        if crlb.is_some_and(|c| c > self.uninformative_m) {
            return PixelEstimate::invalid(Validity::NoSignal);
        }
        PixelEstimate {
            path_m: tau * SPEED_OF_LIGHT,
            amplitude: a,
            offset: b,
            crlb_path_m: crlb,
            validity,
        }
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// The cubic Hermite interpolant on [0, 1] with values g0, g1 and slopes d0, d1 (per unit t).
#[inline]
fn hermite(g0: f64, g1: f64, d0: f64, d1: f64, t: f64) -> f64 {
    let t2 = t * t;
    let t3 = t2 * t;
    (2.0 * t3 - 3.0 * t2 + 1.0) * g0
        + (t3 - 2.0 * t2 + t) * d0
        + (-2.0 * t3 + 3.0 * t2) * g1
        + (t3 - t2) * d1
}

/// The t in [0, 1] maximising the Hermite cubic, given d0 >= 0 >= d1: the root of its
/// derivative A t^2 + B t + C where it crosses from + to -.
#[inline]
fn hermite_argmax(g0: f64, g1: f64, d0: f64, d1: f64) -> f64 {
    let a = 6.0 * g0 + 3.0 * d0 - 6.0 * g1 + 3.0 * d1;
    let b = -6.0 * g0 - 4.0 * d0 + 6.0 * g1 - 2.0 * d1;
    let c = d0;
    let t = if a.abs() <= 1e-12 * (b.abs() + c.abs()) {
        if b != 0.0 {
            -c / b
        } else {
            0.5
        }
    } else {
        let disc = (b * b - 4.0 * a * c).max(0.0);
        // Stable roots: q = -(b + sign(b) sqrt(disc)) / 2, roots q / a and c / q.
        let q = -0.5 * (b + b.signum() * disc.sqrt());
        let r1 = q / a;
        let r2 = if q != 0.0 { c / q } else { r1 };
        // The maximum is where the derivative decreases through zero: 2 a t + b < 0.
        let pick = |r: f64| (0.0..=1.0).contains(&r) && 2.0 * a * r + b <= 0.0;
        if pick(r1) {
            r1
        } else if pick(r2) {
            r2
        } else if (0.0..=1.0).contains(&r1) {
            r1
        } else {
            r2
        }
    };
    t.clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
