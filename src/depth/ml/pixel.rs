//! One pixel's maximum-likelihood search (the module comment of `ml` gives the maths): the
//! coarse maximum of g, the safeguarded steps on g' to one fine cell, the Hermite maximum
//! there, and the finish (gain, offset, residual, CRLB and validity).

use super::*;

impl MlPlan {
    /// Estimate one pixel from its M samples `m` (the plan's delay order). `sigma` is the
    /// noise standard deviation if known; otherwise it is estimated from the residual when
    /// M exceeds the number of unknowns. `scratch` holds at least [`MlPlan::scratch_len`] values.
    ///
    /// On x86-64 machines with AVX2 and FMA the same code runs compiled for them (chosen at
    /// run time); elsewhere the portable build runs. Results agree to rounding.
    ///
    /// A valid estimate then faces the distant-hypothesis test
    /// ([`MlPlan::distant_check`]), and the multipath bound where the plan has one
    /// ([`MlPlan::multipath_bound`]).
    pub fn estimate(&self, m: &[f64], sigma: Option<f64>, scratch: &mut [f64]) -> PixelEstimate {
        let est = self.estimate_local(m, sigma, scratch);
        let at = scratch.len() - self.distant_scratch_len();
        let mut est = self.distant_check(m, sigma, est, &mut scratch[at..]);
        self.multipath_bound(m, sigma, &mut est);
        est
    }

    /// [`MlPlan::estimate`] without the distant-hypothesis test.
    pub fn estimate_local(
        &self,
        m: &[f64],
        sigma: Option<f64>,
        scratch: &mut [f64],
    ) -> PixelEstimate {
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
    pub(super) unsafe fn estimate_avx2(
        &self,
        m: &[f64],
        sigma: Option<f64>,
        scratch: &mut [f64],
    ) -> PixelEstimate {
        self.estimate_with::<Avx2>(m, sigma, scratch)
    }

    pub(super) fn estimate_portable(
        &self,
        m: &[f64],
        sigma: Option<f64>,
        scratch: &mut [f64],
    ) -> PixelEstimate {
        self.estimate_with::<Portable>(m, sigma, scratch)
    }

    #[inline(always)]
    pub(super) fn estimate_with<K: Kernel>(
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
    pub(super) fn bracketed<K: Kernel>(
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
    pub(super) fn gram_at(&self, j: usize) -> [f64; 12] {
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
    pub(super) fn residual_of_fit(&self, mt: &[f64], energy: f64, j: usize, t: f64, g: f64) -> f64 {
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
    pub(super) fn residual(&self, mt: &[f64], j: usize, t: f64, g: f64) -> f64 {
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
    pub(super) fn finish(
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
        let known = sigma.is_some();
        // Unknown noise: from the residual of the fit, with its own threshold.
        let (sigma, threshold) = match sigma {
            Some(s) => (Some(s), self.known_threshold),
            None => {
                let s = (dof > 0).then(|| {
                    let energy: f64 = mt[..self.m].iter().map(|v| v * v).sum();
                    (self.residual_of_fit(mt, energy, j, t, g) / dof as f64).sqrt()
                });
                (s, self.residual_threshold)
            }
        };
        if let Some(s) = sigma {
            if g.partial_cmp(&(threshold * s)).is_none_or(|o| o.is_lt()) {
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
        // The bound at the gain's lower confidence bound (`MlParams::gain_margin`); past
        // detection g > threshold sigma > margin sigma, so that gain is positive.
        let crlb = sigma
            .map(|s| s / ((g - self.gain_margin * s) / norm * info.sqrt()) * SPEED_OF_LIGHT)
            .filter(|c| c.is_finite());
        // A bound wider than a guess spread uniformly over the window says the samples do
        // not determine the delay: no usable signal.
        if crlb.is_some_and(|c| c > self.uninformative_m) {
            return PixelEstimate::invalid(Validity::NoSignal);
        }
        // The fit test, sigma known: a residual no single echo leaves.
        if let (true, Some(s)) = (known && self.fit_threshold.is_finite(), sigma) {
            let energy: f64 = mt[..self.m].iter().map(|v| v * v).sum();
            if self.residual_of_fit(mt, energy, j, t, g) > self.fit_threshold * s * s {
                return PixelEstimate {
                    path_m: 0.0,
                    amplitude: a,
                    offset: b,
                    crlb_path_m: None,
                    validity: Validity::Mixed,
                };
            }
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
