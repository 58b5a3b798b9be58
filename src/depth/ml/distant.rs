//! The distant-hypothesis test: a valid delay must fit the samples clearly better than
//! every delay of another lobe, inside the window or beyond it.
//!
//! **Why.** A LiFi correlation is not one peak: LiFiMAX's has side lobes 19.6 ns either
//! side of its main lobe at 0.62 of its height, and further ones beyond. The ML search
//! looks for the main lobe inside the swept window (the delays tau whose peak s = tau +
//! lag_peak lies between the first and last delay). A surface whose path lies a lobe
//! spacing beyond the window (a back wall behind the target) puts its side lobe there, and
//! over a window narrower than the lobe spacing the side lobe and a main lobe have the
//! same shape: measured on the 9 ns windows of 16 delays 0.6 ns apart, the best in-window
//! template matches a template from 20 ns further with correlation 0.99996. Such a pixel
//! fits the window as well as a real target does and came back valid, 6 m off.
//!
//! **The test.** Let c^(tau) be the unit templates of the plan (the `ml` module comment)
//! and g(tau) = <m~, c^(tau)>. Besides the refined maximum tau^ (g_in = g(tau^)), g is
//! evaluated on a grid of spacing h (the coarse search's, a main-lobe width / 8) over
//! every delay the scene can produce: the reference's whole domain, or the path range a
//! bench states ([`Distant::new`]). The main peak's basin is the run of grid points
//! around tau^ over which g falls monotonically away from it; every local maximum of g
//! outside the basin is a rival hypothesis tau_k, its value g_k taken at the parabola
//! through it and its neighbours. Twice the log-likelihood ratio of the window's fit over
//! the rival's (noise sigma, gains free) is (g_in^2 - g_k^2) / sigma^2, and the pixel stays
//! valid only when, for every rival,
//!
//! g_in^2 - g_k^2 > z^2 sigma^2,   Q(z) = the stated rate.
//!
//! Under a rival's truth (a surface at tau_k with gain a, A = a |u~(tau_k)| / sigma),
//! g_k ~ A and g_in ~ rho A with rho = <c^(tau^), c^(tau_k)>, and g_in - g_k is Gaussian
//! with mean -A (1 - rho) sigma and variance 2 (1 - rho) sigma^2. The left side then
//! exceeds z^2 sigma^2 with probability Q(z^2 / (A (1 + rho)) + A (1 - rho)) /
//! sqrt(2 (1 - rho))), largest at A = z / sqrt(1 - rho^2), where it is Q(z sqrt(2 / (1 +
//! rho))) <= Q(z): the rate holds for every gain and every rival (the rival's own
//! maximisation over its lobe, one more degree of freedom, is neglected). A rival that
//! fits better and lies beyond the window makes the pixel [`Validity::PeakOutsideWindow`];
//! otherwise it is [`Validity::Ambiguous`]. A real target passes once A^2 (1 - rho^2) >
//! z^2: over a window narrower than the lobe spacing rho is near 1 and the test asks for
//! an SNR the samples rarely have, so such a delay set cannot tell a target from a side
//! lobe and its pixels say so rather than guess. Delays spanning a lobe spacing, or a
//! stated range of surfaces that leaves the far ones out, make the rivals distinct.
//!
//! **The screen.** Most valid pixels are bright enough that no rival can come close, and
//! for those the grid is skipped: with r = m~ - g_in c^(tau^), every rival's g is at most
//! g_in rho + |r| sqrt(1 - rho^2), rho the largest correlation of c^(tau^) with a rival
//! (tabulated per fine delay, with the grid's and the parabola's slack added), so when that
//! bound squared stays below g_in^2 - z^2 sigma^2 the pixel passes as the full test would
//! pass it (tested verdict for verdict). On the synthetic bench frame (M = 16, 640 x 240,
//! surfaces stated) it took the test's cost from 2.5x to 1.66x the estimator without it.
//!
//! **Close rivals.** A rival the parabola's bound would count but its grid point alone does
//! not is settled by its maximum, searched in stages (`lobe_max`); and the grid is halved
//! (at most four times) while the parabola's slack exceeds 0.01 of |m~|.
//!
//! The same test catches the threshold effect's gross errors: near detection, noise can
//! lift a secondary peak of g inside the window above the true one; such pixels are close
//! calls between two lobes and become ambiguous instead of valid 6 m off.

use super::*;
use screen::screen_passes;

/// Grid points per block of the sums: two AVX2 registers of single precision.
const BLOCK: usize = 16;

/// The rival hypotheses of one plan: grid delays and their unit templates.
#[derive(Debug, Clone)]
pub(super) struct Distant {
    /// Grid delays tau_k, seconds, ascending.
    taus: Vec<f64>,
    /// c^(tau_k) in blocks of [`BLOCK`] grid points, sample-major within a block: sample
    /// i of point b BLOCK + l at (b M + i) BLOCK + l (zeros where the template is
    /// constant, and for the padding past the last point), so a block's g are BLOCK
    /// accumulators kept in registers over the M samples. Single precision: g to a few
    /// parts in 10^7 of |m~|, far inside the test's margin of z sigma.
    rows: Vec<f32>,
    /// z of the test: the normal quantile of 1 - the stated rate.
    z: f64,
    /// A rival lies farther than this from tau^, seconds: half a main-lobe width, so the
    /// main lobe's own flanks are never rivals.
    reach: f64,
    /// How far the parabola through a lobe's top three grid points can fall short of the
    /// lobe's maximum, per unit |m~| (see [`Distant::parabola_slack`]).
    epsilon: f64,
    /// [`Distant::closest_rival`].
    closest: f64,
    /// Per fine delay j of the plan: the largest <c^(tau_j), c^(tau_k)> over the grid
    /// points farther than `reach`, plus the grid's and the parabola's slack (so it bounds
    /// the correlation with any rival delay), capped at 1. The screen of
    /// [`MlPlan::distant_check`] (see [`screen_passes`]).
    rho_max: Vec<f32>,
    /// Unit templates every grid spacing / [`FINE`] over the grid, row-major (M values a
    /// row), single precision: a rival's lobe searched at that spacing costs M
    /// multiplications per point ([`Distant::rival_reaches`]). Empty until
    /// [`Distant::prepare_fine`].
    fine_rows: Vec<f32>,
    /// How far the parabola through the best of the fine points and its neighbours can fall
    /// short of the lobe's maximum, per unit |m~| (measured as `epsilon` is, on the fine
    /// spacing).
    fine_slack: f64,
    /// The reference, the plan's delays (s) and offset, for [`Distant::exact_max`].
    reference: ReferenceCurve,
    delays: Vec<f64>,
    offset: Offset,
}

/// The points of grid block `b` (bit l for point b [`BLOCK`] + l) where g (`g`, the `n`
/// grid points and their padding) reaches `cut` and is a local maximum (no smaller than
/// either neighbour; the grid's ends have one). Inside the grid four points a compare
/// (SSE, which every x86-64 has), at its ends one by one.
#[inline]
fn local_maxima(g: &[f32], n: usize, b: usize, cut: f32) -> u32 {
    let base = b * BLOCK;
    #[cfg(target_arch = "x86_64")]
    if base > 0 && base + BLOCK < n {
        use std::arch::x86_64::*;
        let w = &g[base - 1..base + BLOCK + 1];
        let mut mask = 0u32;
        // SAFETY: SSE is part of x86-64; w[4q..4q + 6] lies inside w (BLOCK + 2 values).
        unsafe {
            let c = _mm_set1_ps(cut);
            for q in 0..BLOCK / 4 {
                let at = w.as_ptr().add(4 * q);
                let (l, v, r) = (
                    _mm_loadu_ps(at),
                    _mm_loadu_ps(at.add(1)),
                    _mm_loadu_ps(at.add(2)),
                );
                let peak = _mm_and_ps(
                    _mm_cmpge_ps(v, c),
                    _mm_and_ps(_mm_cmpge_ps(v, l), _mm_cmpge_ps(v, r)),
                );
                mask |= (_mm_movemask_ps(peak) as u32) << (4 * q);
            }
        }
        return mask;
    }
    let mut mask = 0u32;
    for l in 0..BLOCK {
        let k = base + l;
        let v = g[k];
        let left = if k > 0 { g[k - 1] } else { f32::NEG_INFINITY };
        let right = if k + 1 < n {
            g[k + 1]
        } else {
            f32::NEG_INFINITY
        };
        let peak = k < n && v >= cut && v >= left && v >= right;
        mask |= (peak as u32) << l;
    }
    mask
}

/// The set bits of a mask, lowest first.
struct Bits(u32);

impl Iterator for Bits {
    type Item = usize;

    #[inline]
    fn next(&mut self) -> Option<usize> {
        (self.0 != 0).then(|| {
            let l = self.0.trailing_zeros() as usize;
            self.0 &= self.0 - 1;
            l
        })
    }
}

impl Distant {
    /// The grid over `range` (seconds; cut to the delays whose samples all stay inside
    /// the reference's domain) at spacing `h`, for the plan's delays and offset. None when
    /// the range holds fewer than three grid points.
    pub(super) fn new(
        reference: &ReferenceCurve,
        delays: &[f64],
        offset: Offset,
        range: (f64, f64),
        h: f64,
        rate: f64,
    ) -> Option<Distant> {
        let reach = 0.5 * reference.main_lobe_width();
        let (lo, hi) = reference.domain();
        let smin = delays.iter().copied().fold(f64::INFINITY, f64::min);
        let smax = delays.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let from = range.0.max(smax - hi);
        let to = range.1.min(smin - lo);
        if !(h > 0.0 && to - from >= 2.0 * h) {
            return None;
        }
        let n = ((to - from) / h).floor() as usize + 1;
        let m = delays.len();
        let taus: Vec<f64> = (0..n).map(|k| from + k as f64 * h).collect();
        let mut rows = vec![0f32; n.div_ceil(BLOCK) * BLOCK * m];
        for (k, &tau) in taus.iter().enumerate() {
            let (b, l) = (k / BLOCK, k % BLOCK);
            for (i, v) in template(reference, delays, offset, tau)
                .into_iter()
                .enumerate()
            {
                rows[(b * m + i) * BLOCK + l] = v as f32;
            }
        }
        let p = if rate.is_nan() {
            1e-6
        } else {
            rate.clamp(1e-300, 0.5)
        };
        let z = detection::bisect(0.0, 40.0, |z| detection::normal_tail(z) > p);
        let mut d = Distant {
            taus,
            rows,
            z,
            reach,
            epsilon: 0.0,
            closest: 0.0,
            rho_max: Vec::new(),
            fine_rows: Vec::new(),
            fine_slack: f64::INFINITY,
            reference: reference.clone(),
            delays: delays.to_vec(),
            offset,
        };
        d.epsilon = d.parabola_slack(reference, delays, offset);
        d.closest = d.closest_rival(
            reference,
            delays,
            offset,
            (smin - reference.peak_lag(), smax - reference.peak_lag()),
        );
        Some(d)
    }

    /// The largest <c^(tau), c^(tau_k)> between a delay tau inside the window (`inside`,
    /// nine points across it) and a rival grid point farther than `reach`: how alike the
    /// window's targets and the scene's other lobes look. Near 1 the test can pass almost
    /// no pixel (see the module comment).
    fn closest_rival(
        &self,
        reference: &ReferenceCurve,
        delays: &[f64],
        offset: Offset,
        inside: (f64, f64),
    ) -> f64 {
        (0..9)
            .map(|q| {
                let tau = inside.0 + (inside.1 - inside.0) * q as f64 / 8.0;
                self.likest_rival(&template(reference, delays, offset, tau), tau)
            })
            .fold(-1.0, f64::max)
    }

    /// The largest <t, c^(tau_k)> of the unit template `t` (at `tau`) over the grid points
    /// farther than `reach` from `tau` (-inf without any).
    fn likest_rival(&self, t: &[f64], tau: f64) -> f64 {
        let m = t.len();
        let mut worst = f64::NEG_INFINITY;
        for (k, &tk) in self.taus.iter().enumerate() {
            if (tk - tau).abs() <= self.reach {
                continue;
            }
            let (b, l) = (k / BLOCK, k % BLOCK);
            let rho: f64 = (0..m)
                .map(|i| t[i] * self.rows[(b * m + i) * BLOCK + l] as f64)
                .sum();
            worst = worst.max(rho);
        }
        worst
    }

    /// The parabola's shortfall: for noiseless unit pixels m~ = c^(tau') at delays tau'
    /// every h / 16 over the grid, the largest 1 - (the peak of the parabola through the
    /// grid point nearest tau' and its neighbours), doubled, plus 1e-5 for the single-
    /// precision sums. Noise adds to g a function of tau as smooth as the templates, so
    /// the same margin covers it to first order. The test takes a rival's maximum as its
    /// parabola's peak plus this times |m~|: a rival it cannot tell from the fit is
    /// counted, never missed (at the price of a few pixels marked ambiguous that a finer
    /// search would keep).
    fn parabola_slack(&self, reference: &ReferenceCurve, delays: &[f64], offset: Offset) -> f64 {
        let (m, n) = (delays.len(), self.taus.len());
        let h = self.taus[1] - self.taus[0];
        let g = |k: usize, t: &[f64]| -> f64 {
            let (b, l) = (k / BLOCK, k % BLOCK);
            (0..m)
                .map(|i| t[i] * self.rows[(b * m + i) * BLOCK + l] as f64)
                .sum()
        };
        let template_at = |tau: f64| template(reference, delays, offset, tau);
        2.0 * parabola_shortfall((self.taus[0], h, n), 16, template_at, g) + 1e-5
    }

    /// How far the parabola through a rival's top three grid points can fall short of its
    /// maximum, per unit |m~|.
    pub(super) fn slack(&self) -> f64 {
        self.epsilon
    }

    /// Grid points of the test.
    pub(super) fn len(&self) -> usize {
        self.taus.len()
    }

    /// Scratch for g: the grid points rounded up to whole blocks.
    pub(super) fn padded(&self) -> usize {
        self.taus.len().div_ceil(BLOCK) * BLOCK
    }

    /// g at every grid point (and the padding) for the centred samples `mt` (M values)
    /// into `g` ([`Distant::padded`] values).
    /// Also each block's largest g into `tops` (one per block), so the scan skips the
    /// blocks no rival reaches.
    #[inline(always)]
    fn sums(&self, mt: &[f32], g: &mut [f32], tops: &mut [f32]) {
        let m = mt.len();
        for ((gb, rows), top) in g
            .chunks_exact_mut(BLOCK)
            .zip(self.rows.chunks_exact(m * BLOCK))
            .zip(tops.iter_mut())
        {
            let mut acc = [0.0f32; BLOCK];
            for (&x, row) in mt.iter().zip(rows.chunks_exact(BLOCK)) {
                for (a, &c) in acc.iter_mut().zip(row) {
                    *a += x * c;
                }
            }
            gb.copy_from_slice(&acc);
            *top = acc
                .iter()
                .fold(f32::NEG_INFINITY, |t, &v| if v > t { v } else { t });
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn sums_avx2(&self, mt: &[f32], g: &mut [f32], tops: &mut [f32]) {
        self.sums(mt, g, tops)
    }
}

/// The largest shortfall below a noiseless unit pixel's maximum of the parabola through
/// the grid point nearest its delay and that point's neighbours: pixels at `sub` delays per
/// cell of a grid of `n` points from `tau0` every `h` (s), `template_at` their templates and
/// `g(k, t)` grid point k's g for template t. Where the nearest point is not a local
/// maximum of g the pixel is skipped (its lobe's top lies at another point).
fn parabola_shortfall(
    (tau0, h, n): (f64, f64, usize),
    sub: usize,
    template_at: impl Fn(f64) -> Vec<f64>,
    g: impl Fn(usize, &[f64]) -> f64,
) -> f64 {
    let mut worst: f64 = 0.0;
    for q in sub..(n - 1) * sub {
        let t = template_at(tau0 + q as f64 * h / sub as f64);
        let k = ((q + sub / 2) / sub).clamp(1, n - 2);
        let (left, mid, right) = (g(k - 1, &t), g(k, &t), g(k + 1, &t));
        if !(mid >= left && mid >= right) {
            continue;
        }
        let curv = left - 2.0 * mid + right;
        let peak = if curv < 0.0 {
            mid - 0.125 * (right - left).powi(2) / curv
        } else {
            mid
        };
        let top: f64 = t.iter().map(|v| v * v).sum::<f64>().sqrt();
        worst = worst.max(top - peak);
    }
    worst
}

/// The unit template c^(tau) (centred with a free offset), zeros where it is constant.
fn template(reference: &ReferenceCurve, delays: &[f64], offset: Offset, tau: f64) -> Vec<f64> {
    let u: Vec<f64> = delays.iter().map(|&s| reference.eval(s - tau)).collect();
    let mu = match offset {
        Offset::Free => mean(&u),
        Offset::Zero => 0.0,
    };
    let norm = u.iter().map(|v| (v - mu).powi(2)).sum::<f64>().sqrt();
    if norm > 0.0 {
        u.iter().map(|v| (v - mu) / norm).collect()
    } else {
        vec![0.0; u.len()]
    }
}

impl MlPlan {
    /// The distant-hypothesis test on a valid estimate `est` of the samples `m` (see the
    /// module comment), with the noise `sigma` if known (else from the fit's residual).
    /// Returns the estimate unchanged, or marked [`Validity::Ambiguous`] or
    /// [`Validity::PeakOutsideWindow`] (path and bound kept, as that code keeps them).
    /// `g` is scratch of at least [`MlPlan::distant_scratch_len`] values.
    pub fn distant_check(
        &self,
        m: &[f64],
        sigma: Option<f64>,
        est: PixelEstimate,
        g: &mut [f64],
    ) -> PixelEstimate {
        let Some(d) = &self.distant else {
            return est;
        };
        if !est.validity.is_valid() {
            return est;
        }
        let mm = self.m;
        let mu = match self.offset {
            Offset::Free => mean(m),
            Offset::Zero => 0.0,
        };
        let Some((j, c_in)) = self.distant_row(est.path_m) else {
            return est;
        };
        let tau = est.path_m / SPEED_OF_LIGHT;
        let (mut g_in, mut energy) = (0.0, 0.0);
        for (&v, &c) in m.iter().zip(c_in) {
            let x = v - mu;
            g_in += x * c;
            energy += x * x;
        }
        let Some(floor) = self.distant_floor(g_in, energy, sigma) else {
            return est;
        };
        if screen_passes(g_in, energy, floor, d.rho_max[j] as f64) {
            #[cfg(test)]
            tests::SCREENED.with(|n| n.set(n.get() + 1));
            return est;
        }
        // The grid's g lies below a lobe's maximum by at most the coarse search's slack
        // |m~| (see `MlPlan::coarse_slack`, the same spacing; doubled, as it was measured
        // on the window's templates).
        let norm = energy.sqrt();
        let slack = 2.0 * self.coarse_slack * norm;
        let (n, padded) = (d.len(), d.padded());
        let blocks = padded / BLOCK;
        let halves = (padded + mm + blocks).div_ceil(2);
        let scratch = &mut g[..halves];
        // SAFETY: `scratch` is `halves` f64, whose bytes are 2 halves f32 at an alignment
        // of 8 >= 4, borrowed mutably through it.
        let single = unsafe {
            std::slice::from_raw_parts_mut(scratch.as_mut_ptr().cast::<f32>(), 2 * halves)
        };
        let (g32, rest) = single.split_at_mut(padded);
        let (mt, tops) = rest.split_at_mut(mm);
        let tops = &mut tops[..blocks];
        for (t, &v) in mt.iter_mut().zip(m) {
            *t = (v - mu) as f32;
        }
        #[cfg(target_arch = "x86_64")]
        if self.avx2 {
            // SAFETY: `avx2` is set only when the CPU reports AVX2 and FMA.
            unsafe { d.sums_avx2(mt, g32, tops) };
        } else {
            d.sums(mt, g32, tops);
        }
        #[cfg(not(target_arch = "x86_64"))]
        d.sums(mt, g32, tops);
        // A grid point below `cut` lies under `floor` wherever its lobe's maximum is.
        let cut = floor.max(0.0).sqrt() - slack - d.epsilon * norm;
        let mut verdict = Validity::Valid;
        let cut32 = cut as f32;
        let g: &[f32] = g32;
        let candidates = (0..blocks)
            .filter(|&b| tops[b] >= cut32)
            .flat_map(|b| Bits(local_maxima(g, n, b, cut32)).map(move |l| b * BLOCK + l));
        for k in candidates {
            if (d.taus[k] - tau).abs() <= d.reach {
                continue;
            }
            let gk = g[k] as f64;
            let left = if k > 0 {
                g[k - 1] as f64
            } else {
                f64::NEG_INFINITY
            };
            let right = if k + 1 < n {
                g[k + 1] as f64
            } else {
                f64::NEG_INFINITY
            };
            let (mut peak, mut vertex) = (gk, 0.0);
            if left.is_finite() && right.is_finite() {
                let curv = left - 2.0 * gk + right;
                if curv < 0.0 {
                    peak -= 0.125 * (right - left).powi(2) / curv;
                    vertex = 0.5 * (left - right) / curv;
                }
            }
            let upper = peak + d.epsilon * norm;
            if upper <= 0.0 || upper * upper < floor {
                continue;
            }
            let beyond = d.taus[k] < self.inside.0 || d.taus[k] > self.inside.1;
            // Once the pixel is ambiguous, only a rival beyond the window that may fit
            // better than the window's own maximum changes its verdict.
            if verdict == Validity::Ambiguous && !(beyond && upper > g_in) {
                continue;
            }
            // The parabola's bound counts this rival. Its grid point alone (an exact sample
            // of g, to the single-precision sums' 1e-5 |m~|) may already count it;
            // otherwise its exact maximum decides.
            let sample = gk - 1e-5 * norm;
            let top = if sample > 0.0 && sample * sample >= floor {
                peak
            } else {
                match d.rival_reaches((m, mt), mu, (k, vertex), floor.max(0.0).sqrt(), norm) {
                    Some(top) => top,
                    None => continue,
                }
            };
            if top > g_in && beyond {
                verdict = Validity::PeakOutsideWindow;
                break;
            }
            verdict = Validity::Ambiguous;
        }
        PixelEstimate {
            validity: verdict,
            ..est
        }
    }

    /// With the distant-hypothesis test, how alike a target inside the window and the
    /// closest rival lobe look (their templates' correlation, up to 1) and the SNR a
    /// target needs to pass, A = z / sqrt(1 - rho^2) in noise units of its template's
    /// norm: near 1 and huge for a window narrower than the lobe spacing with far surfaces
    /// possible. None without the test or without rivals.
    pub fn distant_closest(&self) -> Option<(f64, f64)> {
        let d = self.distant.as_ref()?;
        (d.closest > -1.0).then(|| {
            let r = d.closest.min(1.0);
            (r, d.z / (1.0 - r * r).max(1e-300).sqrt())
        })
    }

    /// Scratch [`MlPlan::distant_check`] needs: g at every grid point (in whole blocks),
    /// the M centred samples and each block's largest g, in single precision (two per
    /// value).
    pub fn distant_scratch_len(&self) -> usize {
        self.distant.as_ref().map_or(0, |d| {
            (d.padded() + self.m + d.padded() / BLOCK).div_ceil(2)
        })
    }
}

mod lobe_max;
mod screen;
#[cfg(test)]
mod tests;
