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

mod fine8;
mod kernel;
mod lanes;
mod simd;
mod wide;

use super::estimate::{Offset, PixelEstimate, Validity};
use super::reference::ReferenceCurve;
use hw_sim::units::SPEED_OF_LIGHT;
use kernel::{avx2_available, avx512_available, Avx2, Kernel, Portable};
pub use lanes::{gather_lanes_f32, LaneResults, PixelResults, LANES};
pub use wide::{WideResults, WIDE};

/// Tuning of the `ml` estimator.
#[derive(Debug, Clone, PartialEq)]
pub struct MlParams {
    /// Whether b is estimated.
    pub offset: Offset,
    /// Coarse search points per main-lobe width of the reference. 8 keeps every coarse
    /// step inside the half-width of g's main peak.
    pub coarse_per_lobe: f64,
    /// Fine grid points per main-lobe width (Hermite refinement between them); the step
    /// is also at most half the reference's sample spacing, because the spline's third
    /// derivative jumps at its knots. Then the interpolation error of the delay stays far
    /// below the bound at 100 dB SNR for both sources.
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
            fine_per_lobe: 256.0,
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

/// The delays tau a plan searches, seconds, for finite `delays` against `reference`.
pub(crate) struct SearchRange {
    /// tau for which the correlation peak s = tau + peak lies in [smin, smax].
    pub inside: (f64, f64),
    /// `inside` widened by half a main lobe on each side (so a peak just outside is seen
    /// as such), cut to the tau that keep every s_i - tau in the reference's domain.
    pub range: (f64, f64),
    /// The first and last delay.
    pub smin: f64,
    pub smax: f64,
}

impl SearchRange {
    pub(crate) fn new(reference: &ReferenceCurve, delays: &[f64]) -> Result<Self, PlanError> {
        let smin = delays.iter().copied().fold(f64::INFINITY, f64::min);
        let smax = delays.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = reference.domain();
        let lobe = reference.main_lobe_width();
        let peak = reference.peak_lag();
        let inside = (smin - peak, smax - peak);
        let want = (inside.0 - 0.5 * lobe, inside.1 + 0.5 * lobe);
        let feasible = (smax - hi, smin - lo);
        let range = (want.0.max(feasible.0), want.1.min(feasible.1));
        if range.1.is_nan() || range.0.is_nan() || range.1 <= range.0 {
            return Err(PlanError::ReferenceTooShort { lo, hi, smin, smax });
        }
        Ok(SearchRange {
            inside,
            range,
            smin,
            smax,
        })
    }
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
    min_snr: f64,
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
            min_snr: params.min_snr,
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
            no_signal_ratio: no_signal_ratio(params.min_snr, m - p),
            avx2: avx2_available(),
            avx512: avx512_available(),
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
        Ok(plan)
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
    /// g < min_snr sigma. With sigma estimated from the residual |m~|^2 - g^2 (to rounding,
    /// since <m~, c^> = g and |c^| = 1), g < min_snr sqrt(residual / dof) holds exactly when
    /// g / |m~| < min_snr / sqrt(dof + min_snr^2), the ratio `no_signal_ratio` keeps (a
    /// little lower, for rounding). The test is only ever sufficient: a pixel it passes is
    /// refined and judged by [`MlPlan::finish`], so its answer never changes a result.
    #[inline(always)]
    fn surely_no_signal(&self, g_coarse: f64, norm: f64, sigma: Option<f64>) -> bool {
        let bound = g_coarse + self.coarse_slack * norm;
        match sigma {
            Some(s) => bound < self.min_snr * s,
            None => self.no_signal_ratio.is_some_and(|r| bound < r * norm),
        }
    }

    /// Number of delays M.
    pub fn delays(&self) -> usize {
        self.m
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
        self.lanes_scratch_len() + self.wide_scratch_len()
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

    /// Estimate one pixel from its M samples `m` (the plan's delay order). `sigma` is the
    /// noise standard deviation if known; otherwise it is estimated from the residual when
    /// M exceeds the number of unknowns. `scratch` holds at least [`MlPlan::scratch_len`] values.
    ///
    /// On x86-64 machines with AVX2 and FMA the same code runs compiled for them (chosen at
    /// run time); elsewhere the portable build runs. Results agree to rounding.
    pub fn estimate(&self, m: &[f64], sigma: Option<f64>, scratch: &mut [f64]) -> PixelEstimate {
        #[cfg(target_arch = "x86_64")]
        {
            if self.avx2 {
                // SAFETY: `avx2` is set only when the CPU reports AVX2 and FMA.
                return unsafe { self.estimate_avx2(m, sigma, scratch) };
            }
        }
        self.estimate_portable(m, sigma, scratch)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn estimate_avx2(
        &self,
        m: &[f64],
        sigma: Option<f64>,
        scratch: &mut [f64],
    ) -> PixelEstimate {
        self.estimate_with::<Avx2>(m, sigma, scratch)
    }

    fn estimate_portable(
        &self,
        m: &[f64],
        sigma: Option<f64>,
        scratch: &mut [f64],
    ) -> PixelEstimate {
        self.estimate_with::<Portable>(m, sigma, scratch)
    }

    #[inline(always)]
    fn estimate_with<K: Kernel>(
        &self,
        m: &[f64],
        sigma: Option<f64>,
        scratch: &mut [f64],
    ) -> PixelEstimate {
        debug_assert_eq!(m.len(), self.m);
        if m.iter().any(|v| !v.is_finite()) {
            return PixelEstimate::invalid(Validity::NanInput);
        }
        let (mt, acc) = scratch[..self.pixel_scratch_len()].split_at_mut(self.mp);
        let mean_m = match self.offset {
            Offset::Free => mean(m),
            Offset::Zero => 0.0,
        };
        for (t, &v) in mt.iter_mut().zip(m) {
            *t = v - mean_m;
        }
        mt[self.m..].fill(0.0);
        let mt = &*mt;
        let energy: f64 = mt.iter().map(|v| v * v).sum();
        if energy == 0.0 {
            return PixelEstimate::invalid(Validity::NoSignal);
        }
        // Coarse search for the global maximum of g: K sums, blocked so each block of
        // candidates accumulates in registers over the M samples.
        let last = self.n_fine - 1;
        K::coarse(&mt[..self.m], &self.coarse_t, acc);
        let kc = self.coarse_index.len();
        let (mut cbest, mut best_g) = (0, f64::NEG_INFINITY);
        for (c, &g) in acc[..kc].iter().enumerate() {
            if g > best_g {
                best_g = g;
                cbest = c;
            }
        }
        if best_g <= 0.0 || self.surely_no_signal(best_g, energy.sqrt(), sigma) {
            return PixelEstimate::invalid(Validity::NoSignal);
        }
        let best = self.coarse_index[cbest];
        // Fast path: the parabola through the three coarse values around the maximum
        // predicts the peak; secant steps on g' walk to the fine cell where it changes sign.
        if cbest > 0 && cbest + 2 < kc {
            let (gm, g0, gp) = (acc[cbest - 1], acc[cbest], acc[cbest + 1]);
            let curv = gm - 2.0 * g0 + gp;
            let offset = if curv < 0.0 {
                self.fix_offset(cbest, (0.5 * (gm - gp) / curv).clamp(-1.0, 1.0))
            } else {
                0.0
            };
            let mut j = (best as f64 + offset * self.coarse as f64)
                .floor()
                .clamp(0.0, (last - 1) as f64) as usize;
            for _ in 0..FAST_STEPS {
                let (g0, d0, g1, d1) = self.gd2::<K>(mt, j);
                if d0 >= 0.0 && d1 < 0.0 {
                    let t = hermite_argmax(g0, g1, d0, d1);
                    return self.finish(mt, mean_m, j, t, (g0, g1, d0, d1), sigma, Validity::Valid);
                }
                let slope = d1 - d0;
                if slope >= 0.0 {
                    break; // not concave here: leave it to the safeguarded path
                }
                let next = (j as f64 - d0 / slope)
                    .floor()
                    .clamp(0.0, (last - 1) as f64) as usize;
                if next == j {
                    break;
                }
                j = next;
            }
        }
        self.bracketed::<K>(mt, mean_m, best, sigma)
    }

    /// The safeguarded search from fine point `best` (the coarse maximum) for the pixel's
    /// centred samples `mt` (Mp, zero-padded): bracket the + to - sign change of g', then
    /// shrink the bracket to one fine cell. The path a pixel takes when the fast secant
    /// steps cannot (its coarse maximum at an end of the search range, or no cell found).
    #[inline(always)]
    fn bracketed<K: Kernel>(
        &self,
        mt: &[f64],
        mean_m: f64,
        best: usize,
        sigma: Option<f64>,
    ) -> PixelEstimate {
        let last = self.n_fine - 1;
        // Bracket a + to - sign change of g' around the coarse maximum.
        let mut lo = best.saturating_sub(self.coarse);
        let mut hi = (best + self.coarse).min(last);
        let (mut g_lo, mut d_lo) = self.gd::<K>(mt, lo);
        let (mut g_hi, mut d_hi) = self.gd::<K>(mt, hi);
        let mut widen = 0;
        while (d_lo < 0.0 && lo > 0) || (d_hi > 0.0 && hi < last) {
            if widen == 4 {
                return PixelEstimate::invalid(Validity::NotConverged);
            }
            widen += 1;
            if d_lo < 0.0 && lo > 0 {
                lo = lo.saturating_sub(self.coarse);
                (g_lo, d_lo) = self.gd::<K>(mt, lo);
            }
            if d_hi > 0.0 && hi < last {
                hi = (hi + self.coarse).min(last);
                (g_hi, d_hi) = self.gd::<K>(mt, hi);
            }
        }
        // At an end of the search range with g still rising: the peak is outside.
        if d_lo < 0.0 || d_hi > 0.0 {
            let (j, g, d) = if d_lo < 0.0 {
                (lo, g_lo, d_lo)
            } else {
                (hi, g_hi, d_hi)
            };
            return self.finish(
                mt,
                mean_m,
                j,
                0.0,
                (g, g, d, d),
                sigma,
                Validity::PeakOutsideWindow,
            );
        }
        // Shrink the bracket with safeguarded Hermite steps: the maximum of the cubic
        // through (g, g') at the bracket ends proposes the next split point; a step that
        // does not halve the bracket is followed by a bisection.
        let mut bisect_next = false;
        while hi - lo > 1 {
            let span = hi - lo;
            let j = if bisect_next {
                lo + span / 2
            } else {
                let s = span as f64;
                let t = hermite_argmax(g_lo, g_hi, d_lo * s, d_hi * s);
                (lo + (t * s).round() as usize).clamp(lo + 1, hi - 1)
            };
            let (gj, dj) = self.gd::<K>(mt, j);
            if dj >= 0.0 {
                (lo, g_lo, d_lo) = (j, gj, dj);
            } else {
                (hi, g_hi, d_hi) = (j, gj, dj);
            }
            bisect_next = 2 * (hi - lo) > span;
        }
        let t = hermite_argmax(g_lo, g_hi, d_lo, d_hi);
        self.finish(
            mt,
            mean_m,
            lo,
            t,
            (g_lo, g_hi, d_lo, d_hi),
            sigma,
            Validity::Valid,
        )
    }

    /// Entry [`MlPlan::gram`] for fine point j.
    fn gram_at(&self, j: usize) -> [f64; 12] {
        let k = (j + 1).min(self.n_fine - 1);
        let row = |r: usize, slope: bool| {
            let at = r * 2 * self.mp + if slope { self.mp } else { 0 };
            &self.fine[at..at + self.m]
        };
        let basis = [row(j, false), row(j, true), row(k, false), row(k, true)];
        let dot =
            |a: usize, b: usize| -> f64 { basis[a].iter().zip(basis[b]).map(|(x, y)| x * y).sum() };
        let mut g = [0.0; 12];
        let mut e = 0;
        for a in 0..4 {
            for b in a..4 {
                g[e] = dot(a, b);
                e += 1;
            }
        }
        g
    }

    /// The residual |m~ - g c^(tau)|^2 of the fit in cell j at t, for a pixel of energy
    /// |m~|^2 = `energy`: in closed form ([`residual_closed`]) where that keeps its
    /// accuracy, else summed over the samples ([`MlPlan::residual`]). The closed form
    /// cancels: its error is a few ulps of the energy, so it is used only while the
    /// residual is at least [`CLOSED_MIN`] of the energy (a relative error of at most
    /// ~1e-10 there); for a smaller residual (SNR above ~50 dB) the direct sum is taken.
    fn residual_of_fit(&self, mt: &[f64], energy: f64, j: usize, t: f64, g: f64) -> f64 {
        let closed = residual_closed(energy, g, hermite_weights(t), &self.gram[j]);
        if closed >= CLOSED_MIN * energy {
            closed
        } else {
            self.residual(mt, j, t, g)
        }
    }

    /// |m~ - g c^(tau)|^2 at tau = tau0 + (j + t) step, with c^(tau) the cubic Hermite
    /// interpolant of the tabulated templates and slopes at fine points j and j + 1 (so
    /// that <m~, c^(tau)> is exactly the interpolated g).
    fn residual(&self, mt: &[f64], j: usize, t: f64, g: f64) -> f64 {
        let k = (j + 1).min(self.n_fine - 1);
        let [h00, h10, h01, h11] = hermite_weights(t);
        let (rj, rk) = (
            &self.fine[j * 2 * self.mp..(j + 1) * 2 * self.mp],
            &self.fine[k * 2 * self.mp..(k + 1) * 2 * self.mp],
        );
        (0..self.m)
            .map(|i| {
                let c = h00 * rj[i] + h10 * rj[self.mp + i] + h01 * rk[i] + h11 * rk[self.mp + i];
                (mt[i] - g * c).powi(2)
            })
            .sum()
    }

    /// Gain, offset, bound and checks at tau = tau0 + (j + t) step, given g and g' (per
    /// fine step) at fine points j and j + 1.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn finish(
        &self,
        mt: &[f64],
        mean_m: f64,
        j: usize,
        t: f64,
        (g0, g1, d0, d1): (f64, f64, f64, f64),
        sigma: Option<f64>,
        mut validity: Validity,
    ) -> PixelEstimate {
        let k = (j + 1).min(self.n_fine - 1);
        let lerp = |q: usize| self.aux[j][q] + t * (self.aux[k][q] - self.aux[j][q]);
        let g = hermite(g0, g1, d0, d1, t);
        let tau = self.tau0 + (j as f64 + t) * self.step;
        let norm = lerp(AUX_NORM);
        if !(g > 0.0 && norm > 0.0) {
            return PixelEstimate::invalid(Validity::NoSignal);
        }
        let a = g / norm;
        let b = match self.offset {
            Offset::Free => mean_m - a * lerp(AUX_MEAN_U),
            Offset::Zero => 0.0,
        };
        let dof = self.m - self.offset.unknowns();
        // Unknown noise: from the residual of the fit.
        let sigma = sigma.or_else(|| {
            (dof > 0).then(|| {
                let energy: f64 = mt[..self.m].iter().map(|v| v * v).sum();
                (self.residual_of_fit(mt, energy, j, t, g) / dof as f64).sqrt()
            })
        });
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
        let info = lerp(AUX_INFO);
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

/// See [`MlPlan::surely_no_signal`]: min_snr / sqrt(dof + min_snr^2), lowered by 1e-6
/// relative for |c^|^2 = 1 to rounding; None without residual degrees of freedom.
fn no_signal_ratio(min_snr: f64, dof: usize) -> Option<f64> {
    let k2 = min_snr * min_snr;
    (dof > 0 && min_snr > 0.0)
        .then(|| (k2 / (dof as f64 + k2 * (1.0 + 1e-6))).sqrt() * (1.0 - 1e-6))
}

#[inline(always)]
/// The solution of the N x N system a x = r by elimination with partial pivoting; None
/// when a is singular.
fn solve<const N: usize>(mut a: [[f64; N]; N], mut r: [f64; N]) -> Option<[f64; N]> {
    for k in 0..N {
        let p = (k..N).max_by(|&i, &j| a[i][k].abs().total_cmp(&a[j][k].abs()))?;
        a.swap(k, p);
        r.swap(k, p);
        if a[k][k].abs() <= 1e-300 {
            return None;
        }
        for i in k + 1..N {
            let (f, pivot) = (a[i][k] / a[k][k], a[k]);
            for (x, p) in a[i].iter_mut().zip(pivot).skip(k) {
                *x -= f * p;
            }
            r[i] -= f * r[k];
        }
    }
    let mut x = [0.0; N];
    for k in (0..N).rev() {
        let s: f64 = (k + 1..N).map(|j| a[k][j] * x[j]).sum();
        x[k] = (r[k] - s) / a[k][k];
    }
    Some(x)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// The cubic Hermite interpolant on [0, 1] with values g0, g1 and slopes d0, d1 (per unit t).
#[inline]
fn hermite(g0: f64, g1: f64, d0: f64, d1: f64, t: f64) -> f64 {
    let [h00, h10, h01, h11] = hermite_weights(t);
    h00 * g0 + h10 * d0 + h01 * g1 + h11 * d1
}

/// The cubic Hermite basis at t: the weights of g0, d0, g1 and d1.
#[inline(always)]
fn hermite_weights(t: f64) -> [f64; 4] {
    let t2 = t * t;
    let t3 = t2 * t;
    [
        2.0 * t3 - 3.0 * t2 + 1.0,
        t3 - 2.0 * t2 + t,
        -2.0 * t3 + 3.0 * t2,
        t3 - t2,
    ]
}

/// The t in [0, 1] maximising the Hermite cubic, given d0 >= 0 >= d1: the root of its
/// derivative A t^2 + B t + C where it crosses from + to -.
#[inline(always)]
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
    fn the_avx2_kernels_agree_with_the_portable_ones() {
        if !avx2_available() {
            eprintln!("this CPU has no AVX2 + FMA: the portable kernels are the only ones");
            return;
        }
        let c = ReferenceCurve::from_fn(-30e-9, 30e-9, 6001, |x| {
            (-(x / 3e-9).powi(2)).exp() * (1.0 + 0.2 * (x / 2e-9).cos())
        })
        .unwrap();
        let mut rng = hw_sim::rng::Rng::new(11);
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
    /// runs from 0 to about 3 min_snr.
    fn weak_pixel(delays: &[f64], c: &ReferenceCurve, rng: &mut hw_sim::rng::Rng) -> Vec<f64> {
        let tau = -2e-9 + 12e-9 * rng.uniform();
        let a = if rng.uniform() < 0.3 {
            0.0
        } else {
            6.0 * rng.uniform()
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
        let mut rng = hw_sim::rng::Rng::new(23);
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
                            let shortcut =
                                gc > 0.0 && plan.surely_no_signal(gc, energy.sqrt(), sigma);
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
                        plan.estimate_lanes(&lane_major, sigma, &mut s1, &mut o1);
                        full.estimate_lanes(&lane_major, sigma, &mut s2, &mut o2);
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
        let uniform =
            |m: usize| -> Vec<f64> { (0..m).map(|i| i as f64 * 10e-9 / m as f64).collect() };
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
        let mut rng = hw_sim::rng::Rng::new(3);
        for _ in 0..200 {
            let cand: [usize; 8] =
                std::array::from_fn(|_| (rng.uniform() * kc as f64) as usize % kc);
            let x: [f64; 8] = std::array::from_fn(|_| 2.0 * rng.uniform() - 1.0);
            let one: [f64; 8] = std::array::from_fn(|l| plan.fix_offset(cand[l], x[l]));
            // SAFETY: AVX2 and FMA checked above, AVX-512F where it is used.
            let four = unsafe {
                let c4 = [cand[0], cand[1], cand[2], cand[3]];
                lanes::v::to_array(
                    plan.fix_offset_lanes(&c4, std::arch::x86_64::_mm256_loadu_pd(x.as_ptr())),
                )
            };
            assert_eq!(
                four.map(f64::to_bits),
                [0, 1, 2, 3].map(|l| one[l].to_bits())
            );
            if avx512_available() {
                let eight =
                    unsafe {
                        fine8::w::to_array(plan.fix_offset_lanes8(
                            &cand,
                            std::arch::x86_64::_mm512_loadu_pd(x.as_ptr()),
                        ))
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
        let mut rng = hw_sim::rng::Rng::new(5);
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
}
