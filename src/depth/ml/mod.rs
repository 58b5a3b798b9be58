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
//! tabulates them on a fine tau grid once (step: the reference's main-lobe width / 256).
//! Per pixel: a coarse search of g every lobe/8, then safeguarded Hermite steps that shrink
//! the bracket of g' = <m~, dc^/dtau> to one fine cell, and the exact maximum of the cubic
//! Hermite interpolant of g there (from g and g' at the two grid points) by solving its
//! quadratic derivative. The interpolation
//! error of g is O(step^4 g''''), many orders below the noise even at 100 dB SNR, so the
//! estimate is the continuous ML delay, not a grid point.
//!
//! The Cramér–Rao bound is tabulated too: var(tau) >= sigma^2 / (a^2 h(tau)) with
//! h = |P_perp u'|^2 ([`crate::depth::crlb`]).

mod avx2;
mod avx512;
mod avx512_fine;
mod distant;
mod kernel;
mod math;
mod multipath;
mod params;
mod pixel;
mod search_range;
mod simd;
#[cfg(test)]
mod tests;

use super::detection;
use super::estimate::{Offset, PixelEstimate, Validity};
use super::reference::ReferenceCurve;
pub use avx2::{gather_lanes_f32, LaneResults, PixelResults, LANES};
pub use avx512::{WideResults, WIDE};
use kernel::{avx2_available, avx512_available, Avx2, Kernel, Portable};
use math::{hermite, hermite_argmax, hermite_weights, mean, solve};
pub use multipath::MultipathOutcome;
pub use params::{MlParams, GAIN_MARGIN};
use pptof_base::units::SPEED_OF_LIGHT;
pub(crate) use search_range::SearchRange;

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
///
/// ```
/// use pptof::depth::ml::{MlParams, MlPlan};
/// use pptof::depth::reference::ReferenceCurve;
/// use pptof::depth::Validity;
///
/// // A Gaussian correlation lobe of 3 ns, sampled every 10 ps over +-30 ns.
/// let c = ReferenceCurve::from_fn(-30e-9, 30e-9, 6001, |x| (-(x / 3e-9).powi(2)).exp()).unwrap();
/// let delays: Vec<f64> = (0..8).map(|i| i as f64 * 1.5e-9).collect();
/// let plan = MlPlan::new(&c, &delays, &MlParams::default()).unwrap();
/// // A pixel with gain 40, offset 5 and tau = 4.321 ns, noiseless.
/// let m: Vec<f64> = delays.iter().map(|&s| 40.0 * c.eval(s - 4.321e-9) + 5.0).collect();
/// let mut scratch = vec![0.0; plan.scratch_len()];
/// let est = plan.estimate(&m, None, &mut scratch);
/// assert_eq!(est.validity, Validity::Valid);
/// assert!((est.path_m / 299_792_458.0 - 4.321e-9).abs() < 1e-15);
/// // Gain and offset come from the tabulated template norms: good to about 1e-4.
/// assert!((est.amplitude - 40.0).abs() < 4e-3 && (est.offset - 5.0).abs() < 4e-3, "{est:?}");
/// ```
#[derive(Debug, Clone)]
pub struct MlPlan {
    m: usize,
    /// M rounded up to a multiple of four: the stride of the fine table's rows, whose
    /// padding is zero, so the vector kernels need no tails.
    mp: usize,
    offset: Offset,
    /// Detection with sigma known: "no signal" when g < known_threshold sigma.
    known_threshold: f64,
    /// Detection with sigma from the residual (sigma_hat^2 = residual / dof): "no signal"
    /// when g < residual_threshold sigma_hat; infinite when no residual is left.
    residual_threshold: f64,
    /// The length of the templates' curve on the unit sphere, integral |dc^/dtau| dtau.
    curve_length: f64,
    /// The fit test (sigma known): "mixed" when the residual exceeds this times sigma^2;
    /// infinite without the test.
    fit_threshold: f64,
    /// First fine-grid delay and step, seconds.
    tau0: f64,
    step: f64,
    n_fine: usize,
    coarse: usize,
    /// Per fine point j, 2 Mp values: c^(tau_j) then dc^/dtau (tau_j) times the fine step,
    /// each zero-padded from M to Mp, so one pixel's g and g' at j come from one
    /// contiguous block.
    fine: Vec<f64>,
    /// The coarse search's c^ values in blocks of candidates (block, sample, lane), so the
    /// search is K independent sums vectorised across candidates; and their fine indices.
    coarse_t: Vec<f64>,
    /// The same in single precision with Mp samples per block (zero beyond M), for the
    /// lanes' coarse search: it only picks the starting cell, which the double-precision
    /// refinement then moves to the maximum.
    coarse_t32: Vec<f32>,
    coarse_index: Vec<usize>,
    /// Candidates in `coarse_t` including the zero padding.
    coarse_padded: usize,
    /// The gain margin k of the reported bound (`MlParams::gain_margin`), at least 0.
    gain_margin: f64,
    /// Per fine point: |u~| (or |u|), mean(u), h = |P_perp u'|^2 and a zero, packed so the
    /// lanes' interpolation loads one vector per point.
    aux: Vec<[f64; 4]>,
    /// Per fine point j: the Gram matrix of the cell's Hermite basis (c^ and its scaled
    /// slope at j, then at j + 1, or at j again for the last point), its ten distinct
    /// entries row by row (00 01 02 03 11 12 13 22 23 33) and two zeros, so the residual
    /// of a fit in the cell is closed-form ([`MlPlan::residual_of_fit`]).
    gram: Vec<[f64; 12]>,
    /// Delays tau for which the correlation peak lies inside the swept window.
    inside: (f64, f64),
    /// Path spread of a guess uniform over the swept window, (s_max - s_min) c / sqrt 12.
    uninformative_m: f64,
    /// How far the continuous maximum of g can lie above the best coarse candidate, per
    /// unit |m~| (see [`MlPlan::surely_no_signal`]).
    coarse_slack: f64,
    /// With the noise unknown: the g / |m~| below which the fit's own residual puts g
    /// under the detection threshold (None when no residual is left, M = unknowns).
    no_signal_ratio: Option<f64>,
    /// Per coarse candidate, the cubic in the parabola's offset that predicts where the
    /// peak is (see `start_fit`).
    start_fit: Vec<[f64; 4]>,
    /// Whether the CPU runs the AVX2 + FMA build of the kernel.
    avx2: bool,
    /// Whether [`MlPlan::estimate_wide`] runs its AVX-512 build.
    avx512: bool,
    /// The distant-hypothesis test's grid, None without the test.
    distant: Option<Box<distant::Distant>>,
    /// The multipath bound's table, None without the bound.
    multipath: Option<Box<multipath::Multipath>>,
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
        let SearchRange {
            inside,
            range,
            smin,
            smax,
        } = SearchRange::new(reference, delays)?;
        let lobe = reference.main_lobe_width();
        // The spline's third derivative jumps at its knots, so the Hermite steps must also
        // be finer than the reference's sampling.
        let mut step = (lobe / params.fine_per_lobe).min(0.5 * reference.min_spacing());
        while (range.1 - range.0) / step > params.max_fine_points as f64 {
            step *= 2.0;
        }
        let n_fine = ((range.1 - range.0) / step).floor() as usize + 1;
        let coarse = ((lobe / params.coarse_per_lobe) / step).floor().max(1.0) as usize;
        let mp = m.div_ceil(4) * 4;
        let mut plan = MlPlan {
            m,
            mp,
            offset: params.offset,
            known_threshold: f64::INFINITY,
            residual_threshold: f64::INFINITY,
            curve_length: 0.0,
            fit_threshold: match params.fit_false_alarm {
                Some(rate) if m > p => detection::chi2_quantile(m - p, rate),
                _ => f64::INFINITY,
            },
            tau0: range.0,
            step,
            n_fine,
            coarse,
            fine: vec![0.0; n_fine * 2 * mp],
            coarse_t: Vec::new(),
            coarse_t32: Vec::new(),
            coarse_index: Vec::new(),
            coarse_padded: 0,
            aux: vec![[0.0; 4]; n_fine],
            gram: Vec::new(),
            inside,
            uninformative_m: (smax - smin) * SPEED_OF_LIGHT / 12f64.sqrt(),
            coarse_slack: f64::INFINITY,
            start_fit: Vec::new(),
            no_signal_ratio: None,
            avx2: avx2_available(),
            avx512: avx512_available(),
            distant: None,
            multipath: None,
            gain_margin: if params.gain_margin > 0.0 {
                params.gain_margin
            } else {
                0.0
            },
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
            plan.aux[j][AUX_NORM] = n;
            plan.aux[j][AUX_MEAN_U] = mean(&u);
            if n == 0.0 {
                continue;
            }
            let row = j * 2 * mp;
            let proj: f64 = (0..m).map(|i| (u[i] - mu) / n * (du[i] - mdu)).sum();
            let mut dd = 0.0;
            for i in 0..m {
                let c = (u[i] - mu) / n;
                let d = du[i] - mdu;
                plan.fine[row + i] = c;
                plan.fine[row + mp + i] = (d - c * proj) / n * step;
                dd += d * d;
            }
            plan.aux[j][AUX_INFO] = (dd - proj * proj).max(0.0);
        }
        plan.gram = (0..n_fine).map(|j| plan.gram_at(j)).collect();
        plan.set_thresholds(params.false_alarm);
        plan.coarse_slack = plan.coarse_slack();
        let mut j = 0;
        loop {
            plan.coarse_index.push(j);
            if j == n_fine - 1 {
                break;
            }
            j = (j + coarse).min(n_fine - 1);
        }
        // Pad the candidates to a multiple of the register block with zero templates
        // (g = 0 there, which never beats a positive maximum).
        // Layout: block b, sample i, lane l at ((b M + i) BLOCK + l), so each block's
        // accumulation reads one contiguous run.
        let k = plan.coarse_index.len().div_ceil(COARSE_BLOCK) * COARSE_BLOCK;
        plan.coarse_t = vec![0.0; m * k];
        for (c, &j) in plan.coarse_index.iter().enumerate() {
            let (b, l) = (c / COARSE_BLOCK, c % COARSE_BLOCK);
            for i in 0..m {
                plan.coarse_t[(b * m + i) * COARSE_BLOCK + l] = plan.fine[j * 2 * mp + i];
            }
        }
        plan.coarse_t32 = vec![0.0; mp * k];
        for (b, block) in plan.coarse_t.chunks_exact(m * COARSE_BLOCK).enumerate() {
            let to = &mut plan.coarse_t32[b * mp * COARSE_BLOCK..][..m * COARSE_BLOCK];
            for (t, &v) in to.iter_mut().zip(block) {
                *t = v as f32;
            }
        }
        plan.coarse_padded = k;
        plan.start_fit = plan.start_fit();
        plan.distant = params.distant_false_alarm.and_then(|rate| {
            let range = params.distant_range_s.unwrap_or((0.0, f64::INFINITY));
            // The coarse search's spacing, halved while the rivals' parabola slack stays
            // above DISTANT_SLACK (templates that vary fast over the grid, delays spread
            // across lobes), at most four times.
            let mut h = plan.coarse as f64 * step;
            let mut d = distant::Distant::new(reference, delays, params.offset, range, h, rate)?;
            for _ in 0..4 {
                if d.slack() <= DISTANT_SLACK {
                    break;
                }
                h *= 0.5;
                match distant::Distant::new(reference, delays, params.offset, range, h, rate) {
                    Some(finer) => d = finer,
                    None => break,
                }
            }
            d.prepare_fine();
            d.set_screen(&plan.fine, 2 * mp, (plan.tau0, step), m, plan.coarse_slack);
            Some(Box::new(d))
        });
        plan.multipath = params.multipath_rate.map(|rate| {
            let grid = (plan.tau0, step, n_fine);
            Box::new(multipath::Multipath::new(
                reference,
                delays,
                params.offset,
                grid,
                rate,
            ))
        });
        Ok(plan)
    }

    /// The detection thresholds for a false-alarm rate `p_fa` (docs in
    /// [`crate::depth::noise`]): the templates' curve length from the tabulated slopes
    /// (each row holds dc^/dtau times the fine step), n = M - 1 dimensions with a free
    /// offset (M with b = 0), dof = n - 2 for the residual.
    fn set_thresholds(&mut self, p_fa: f64) {
        let mp = self.mp;
        self.curve_length = (0..self.n_fine)
            .map(|j| {
                let d = &self.fine[j * 2 * mp + mp..][..self.m];
                d.iter().map(|v| v * v).sum::<f64>().sqrt()
            })
            .sum();
        let n = match self.offset {
            Offset::Free => self.m - 1,
            Offset::Zero => self.m,
        };
        let p_fa = if p_fa.is_nan() {
            1e-6
        } else {
            p_fa.clamp(1e-300, 1.0)
        };
        self.known_threshold = detection::known_threshold(p_fa, self.curve_length, n);
        let w = detection::residual_threshold(p_fa, self.curve_length, n);
        self.residual_threshold = w.map_or(f64::INFINITY, |(w, one_less)| {
            w * ((n - 2) as f64 / one_less.max(1e-300)).sqrt()
        });
        // Lowered by 1e-6 relative for |c^|^2 = 1 to rounding.
        self.no_signal_ratio = w.map(|(w, _)| w * (1.0 - 1e-6));
    }

    /// The thresholds on g / sigma a pixel must reach: with sigma known, and with sigma
    /// estimated from the residual (infinite when none is left).
    pub fn detection_thresholds(&self) -> (f64, f64) {
        (self.known_threshold, self.residual_threshold)
    }

    /// The length of the templates' curve on the unit sphere, radians.
    pub fn curve_length(&self) -> f64 {
        self.curve_length
    }

    /// Where the fine search starts. The parabola through the best coarse candidate c and
    /// its neighbours puts the peak at x in [-1, 1] coarse steps from c, but g's peak is
    /// not a parabola and its shape changes along the window (the templates are sampled at
    /// the M delays, so their shape repeats with the delay spacing): x is off by 9-16 fine
    /// points for half the pixels of a LiFi sweep, and each fine point of error costs
    /// secant steps. The error is the templates', so it is fitted once per plan: for
    /// noiseless pixels at fine points j* (m~ = c^(tau_j*), at least 16 per candidate),
    /// per candidate c, the true offset (j* - index c) / coarse as a cubic in x, by least
    /// squares. The search ends in the cell where g' changes sign wherever it starts, so
    /// the fit only saves steps; a candidate with fewer than 8 points or a fit that is not
    /// finite keeps x.
    fn start_fit(&self) -> Vec<[f64; 4]> {
        let (mp, kc) = (self.mp, self.coarse_index.len());
        let row = |j: usize| &self.fine[j * 2 * mp..j * 2 * mp + self.m];
        let g = |c: usize, t: &[f64]| -> f64 {
            row(self.coarse_index[c])
                .iter()
                .zip(t)
                .map(|(a, b)| a * b)
                .sum()
        };
        let mut sums = vec![([[0.0f64; 4]; 4], [0.0f64; 4], 0usize); kc];
        let stride = (self.coarse / 16).max(1);
        for js in (0..self.n_fine).step_by(stride) {
            let t = row(js);
            // The best candidate near j*, as the coarse search finds it for this pixel.
            let near = ((js as f64 / self.coarse as f64).round() as usize).min(kc - 1);
            let (lo, hi) = (near.saturating_sub(1), (near + 1).min(kc - 1));
            let c = (lo..=hi).fold(lo, |b, c| if g(c, t) > g(b, t) { c } else { b });
            if c == 0 || c + 2 >= kc {
                continue;
            }
            let (gm, g0, gp) = (g(c - 1, t), g(c, t), g(c + 1, t));
            let curv = gm - 2.0 * g0 + gp;
            if curv.is_nan() || curv >= 0.0 {
                continue;
            }
            let x = (0.5 * (gm - gp) / curv).clamp(-1.0, 1.0);
            let truth = (js as f64 - self.coarse_index[c] as f64) / self.coarse as f64;
            let phi = [1.0, x, x * x, x * x * x];
            let (a, r, n) = &mut sums[c];
            for p in 0..4 {
                for q in 0..4 {
                    a[p][q] += phi[p] * phi[q];
                }
                r[p] += phi[p] * truth;
            }
            *n += 1;
        }
        sums.into_iter()
            .map(|(a, r, n)| match solve(a, r) {
                Some(f) if n >= 8 && f.iter().all(|v| v.is_finite()) => f,
                _ => [0.0, 1.0, 0.0, 0.0],
            })
            .collect()
    }

    /// The start offset for candidate c whose parabola puts the peak at x (see
    /// `start_fit`), in [-1, 1] coarse steps. The lanes do the same operations in the
    /// same order.
    #[inline(always)]
    fn fix_offset(&self, c: usize, x: f64) -> f64 {
        let [a0, a1, a2, a3] = self.start_fit[c];
        (a0 + x * (a1 + x * (a2 + x * a3))).clamp(-1.0, 1.0)
    }

    /// The bound behind [`MlPlan::surely_no_signal`]: g's global maximum tau* either is a
    /// coarse candidate (an end of the range) or has g'(tau*) = 0, and the nearest
    /// candidate tc lies within half a coarse spacing h of it, so by Taylor
    /// g(tc) >= g(tau*) - (h / 2)^2 / 2 max|g''| and |g''| = |<m~, c^''>| <= |m~| max|c^''|.
    /// Returns (h^2 / 8) max|c^''|, with c^'' from the tabulated slopes' differences (10 %
    /// added for the maximum between fine points) and 1e-5 for the single-precision
    /// coarse sums of the lanes. Infinite (the test never fires) when there is no table.
    fn coarse_slack(&self) -> f64 {
        let mp = self.mp;
        let mut max_dd: f64 = 0.0;
        for j in 0..self.n_fine.saturating_sub(1) {
            let d0 = &self.fine[j * 2 * mp + mp..][..self.m];
            let d1 = &self.fine[(j + 1) * 2 * mp + mp..][..self.m];
            let dd: f64 = d0.iter().zip(d1).map(|(a, b)| (b - a).powi(2)).sum();
            max_dd = max_dd.max(dd);
        }
        // The rows hold dc^/dtau times the fine step, so their difference is c'' step^2
        // and (h^2 / 8) |c''| = (coarse^2 / 8) |difference| with h = coarse steps.
        let slack = (self.coarse * self.coarse) as f64 / 8.0 * max_dd.sqrt() * 1.1 + 1e-5;
        if self.n_fine > 1 && slack.is_finite() {
            slack
        } else {
            f64::INFINITY
        }
    }

    /// Whether a pixel whose best coarse g is `g_coarse` and whose centred samples have
    /// norm |m~| = `norm` is below the detection threshold wherever the refinement
    /// would take it: then it is "no signal" without the refinement. g's maximum is at
    /// most g_coarse + slack |m~| (see `coarse_slack`). With sigma known the threshold is
    /// g < u sigma (`known_threshold`). With sigma estimated from the residual |m~|^2 - g^2
    /// (to rounding, since <m~, c^> = g and |c^| = 1), g < k sqrt(residual / dof) holds
    /// exactly when g / |m~| < w, k = w sqrt(dof / (1 - w^2)), the ratio `no_signal_ratio`
    /// keeps (a little lower, for rounding). The test is only ever sufficient: a pixel it passes is
    /// refined and judged by [`MlPlan::finish`], so its answer never changes a result.
    #[inline(always)]
    fn surely_no_signal(&self, g_coarse: f64, norm: f64, sigma: Option<f64>) -> bool {
        let bound = g_coarse + self.coarse_slack * norm;
        match sigma {
            Some(s) => bound < self.known_threshold * s,
            None => self.no_signal_ratio.is_some_and(|r| bound < r * norm),
        }
    }

    /// Number of delays M.
    pub fn delays(&self) -> usize {
        self.m
    }

    /// How the plan treats the samples' offset.
    pub fn offset(&self) -> Offset {
        self.offset
    }

    /// Points of the coarse search and of the fine grid.
    pub fn grid_sizes(&self) -> (usize, usize) {
        (self.coarse_index.len(), self.n_fine)
    }

    /// The range of tau searched, seconds.
    pub fn search_range(&self) -> (f64, f64) {
        (self.tau0, self.tau0 + (self.n_fine - 1) as f64 * self.step)
    }

    /// Length of the scratch [`MlPlan::estimate`], [`MlPlan::estimate_lanes`] and
    /// [`MlPlan::estimate_wide`] need: per lane Mp + the (padded) coarse points, M more, and
    /// the sixteen pixels' rows of the wide search.
    pub fn scratch_len(&self) -> usize {
        self.lanes_scratch_len() + self.wide_scratch_len() + self.distant_scratch_len()
    }

    /// The part of the scratch [`MlPlan::estimate_lanes`] uses.
    fn lanes_scratch_len(&self) -> usize {
        LANES * self.pixel_scratch_len() + self.m
    }

    /// The scratch one pixel uses: its centred samples (Mp, zero-padded) and its coarse
    /// sums, then (lanes only) the samples in single precision, Mp / 2 more.
    fn pixel_scratch_len(&self) -> usize {
        self.mp + self.coarse_padded + self.mp / 2
    }

    /// g and g' (per fine step) at fine point j for the centred measurement `mt`.
    #[inline(always)]
    fn gd<K: Kernel>(&self, mt: &[f64], j: usize) -> (f64, f64) {
        let block = &self.fine[j * 2 * self.mp..(j + 1) * 2 * self.mp];
        K::dot2(mt, &block[..self.mp], &block[self.mp..])
    }

    /// g and g' at fine points j and j + 1 in one pass over their adjacent rows.
    #[inline(always)]
    fn gd2<K: Kernel>(&self, mt: &[f64], j: usize) -> (f64, f64, f64, f64) {
        let rows = &self.fine[j * 2 * self.mp..(j + 2) * 2 * self.mp];
        K::dot4(mt, rows)
    }
}

/// The smallest residual, as a fraction of the pixel's energy, taken in closed form.
const CLOSED_MIN: f64 = 1e-5;

/// |m~ - g c^(tau)|^2 = |m~|^2 - g^2 (2 - w'Gw): with w the Hermite weights at t and G the
/// Gram matrix of the cell's basis (`gram`, as [`MlPlan::gram`]), |c^(tau)|^2 = w'Gw, and
/// <m~, c^(tau)> = g exactly (the interpolated g is the same combination of the four dot
/// products). `simd::residual_closed` does the same operations per lane.
#[inline(always)]
fn residual_closed(energy: f64, g: f64, w: [f64; 4], gram: &[f64; 12]) -> f64 {
    let [g00, g01, g02, g03, g11, g12, g13, g22, g23, g33, _, _] = *gram;
    let [w0, w1, w2, w3] = w;
    let gw0 = g00 * w0 + g01 * w1 + g02 * w2 + g03 * w3;
    let gw1 = g01 * w0 + g11 * w1 + g12 * w2 + g13 * w3;
    let gw2 = g02 * w0 + g12 * w1 + g22 * w2 + g23 * w3;
    let gw3 = g03 * w0 + g13 * w1 + g23 * w2 + g33 * w3;
    let q = w0 * gw0 + w1 * gw1 + w2 * gw2 + w3 * gw3;
    energy - g * g * (2.0 - q)
}

/// Columns of [`MlPlan::aux`].
const AUX_NORM: usize = 0;
const AUX_MEAN_U: usize = 1;
const AUX_INFO: usize = 2;

/// Candidates per register block of the coarse search.
const COARSE_BLOCK: usize = 8;
/// Secant steps the fast path takes before the safeguarded bracket takes over.
const FAST_STEPS: usize = 4;

/// The largest parabola slack of the distant-hypothesis test's grid (per unit |m~|)
/// before its spacing is halved: a rival the bound cannot settle takes the exact search
/// ([`distant`]), which costs M reference evaluations per step.
const DISTANT_SLACK: f64 = 0.01;
