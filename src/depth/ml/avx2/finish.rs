//! The lanes' finish: g and g' at a cell's two ends, the residual (summed or in closed
//! form), the Gram matrices of the lanes' cells, and each lane's gain, offset, CRLB and
//! validity, as `MlPlan::finish` gives them for one pixel.

use super::*;

impl MlPlan {
    /// g and g' (per fine step) at fine points j and j + 1 for each lane's centred samples
    /// (in `lanes_buf`, a stride of [`MlPlan::pixel_scratch_len`] apart): [g(j), g'(j),
    /// g(j + 1), g'(j + 1)], each across the lanes.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(in crate::depth::ml) unsafe fn gd2_lanes<const MP: usize>(
        &self,
        lanes_buf: &[f64],
        j: std::arch::x86_64::__m256d,
    ) -> [std::arch::x86_64::__m256d; 4] {
        use std::arch::x86_64::*;
        let (mp, ps) = (self.padded::<MP>(), self.pixel_scratch_len());
        let idx = v::indices(j);
        let stride = 2 * mp;
        assert!(lanes_buf.len() >= LANES * ps && self.fine.len() == self.n_fine * stride);
        // Partial sums per lane and quantity: acc[l][q], q = c(j), c'(j), c(j+1), c'(j+1).
        let mut acc = [[_mm256_setzero_pd(); 4]; LANES];
        for (l, a) in acc.iter_mut().enumerate() {
            // SAFETY: every lane's j is in 0..=n_fine - 2 (clamped by the caller), so rows j
            // and j + 1 are inside the table; the lane's samples are inside `lanes_buf`.
            debug_assert!(idx[l] + 1 < self.n_fine);
            let pr = self.fine.as_ptr().add(idx[l] * stride);
            let pm = lanes_buf.as_ptr().add(l * ps);
            *a = v::fine_row_dots(pr, pm, mp);
        }
        let h = |q: usize| v::hsum4([acc[0][q], acc[1][q], acc[2][q], acc[3][q]]);
        [h(0), h(1), h(2), h(3)]
    }

    /// [`MlPlan::residual`] per lane: |m~ - g c^(tau)|^2 with the Hermite-interpolated
    /// template in each lane's cell (`j` its first fine point, `t` the position in it).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    pub(in crate::depth::ml) unsafe fn residual_lanes<const MP: usize>(
        &self,
        lanes_buf: &[f64],
        j: &[usize; 4],
        t: std::arch::x86_64::__m256d,
        g: std::arch::x86_64::__m256d,
    ) -> std::arch::x86_64::__m256d {
        use std::arch::x86_64::*;
        let (mp, ps) = (self.padded::<MP>(), self.pixel_scratch_len());
        let w = simd::hermite_weights(t).map(|x| v::to_array(x));
        let ga = v::to_array(g);
        let mut acc = [_mm256_setzero_pd(); LANES];
        for (l, a) in acc.iter_mut().enumerate() {
            // SAFETY: j is in 0..=n_fine - 2 (as for `gd2_lanes`): rows j and j + 1 are inside
            // the table; the lane's samples are inside `lanes_buf`.
            debug_assert!(j[l] + 1 < self.n_fine && lanes_buf.len() >= LANES * ps);
            let pr = self.fine.as_ptr().add(j[l] * 2 * mp);
            let pm = lanes_buf.as_ptr().add(l * ps);
            let h = [0, 1, 2, 3].map(|q| v::splat(w[q][l]));
            *a = v::residual_row(pr, pm, h, v::splat(ga[l]), mp);
        }
        v::hsum4(acc)
    }

    /// The ten entries of [`MlPlan::gram`] at each lane's fine point, entry by entry.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(in crate::depth::ml) unsafe fn gram_lanes(
        &self,
        ja: &[usize; 4],
    ) -> [std::arch::x86_64::__m256d; 10] {
        use std::arch::x86_64::*;
        // SAFETY: every index is a fine point (below n_fine = gram.len()), and each entry
        // holds twelve values.
        let rows = |o: usize| ja.map(|j| _mm256_loadu_pd(self.gram[j].as_ptr().add(o)));
        let [a0, a1, a2, a3] = v::transpose(rows(0));
        let [b0, b1, b2, b3] = v::transpose(rows(4));
        let [c0, c1, _, _] = v::transpose(rows(8));
        [a0, a1, a2, a3, b0, b1, b2, b3, c0, c1]
    }

    /// [`MlPlan::residual_of_fit`] per lane: closed-form, and summed over the samples for
    /// the lanes in `found` where the closed form would lose accuracy.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(in crate::depth::ml) unsafe fn residual_of_fit_lanes<const MP: usize>(
        &self,
        lanes_buf: &[f64],
        (ja, t, g): (
            &[usize; 4],
            std::arch::x86_64::__m256d,
            std::arch::x86_64::__m256d,
        ),
        energy: std::arch::x86_64::__m256d,
        found: std::arch::x86_64::__m256d,
    ) -> std::arch::x86_64::__m256d {
        use std::arch::x86_64::*;
        let w = simd::hermite_weights(t);
        let closed = simd::residual_closed(energy, g, w, self.gram_lanes(ja));
        let ok = _mm256_cmp_pd::<_CMP_GE_OQ>(
            closed,
            _mm256_mul_pd(v::splat(crate::depth::ml::CLOSED_MIN), energy),
        );
        let direct = _mm256_andnot_pd(ok, found);
        if _mm256_movemask_pd(direct) == 0 {
            return closed;
        }
        _mm256_blendv_pd(
            closed,
            self.residual_lanes::<MP>(lanes_buf, ja, t, g),
            direct,
        )
    }

    /// The Hermite maximum in each lane's cell and what [`MlPlan::finish`] derives from it,
    /// stored for every lane (the caller then overwrites the lanes not on the fast path).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(in crate::depth::ml) unsafe fn finish_lanes<const MP: usize>(
        &self,
        [g0, d0, g1, d1]: [std::arch::x86_64::__m256d; 4],
        j: std::arch::x86_64::__m256d,
        (mean, energy, found): (
            std::arch::x86_64::__m256d,
            std::arch::x86_64::__m256d,
            std::arch::x86_64::__m256d,
        ),
        lanes_buf: &[f64],
        sigma: Option<&[f64]>,
        out: &mut LaneResults,
    ) {
        use pptof_base::units::SPEED_OF_LIGHT;
        use std::arch::x86_64::*;
        use v::*;
        let zero = _mm256_setzero_pd();
        let t = simd::hermite_argmax(g0, g1, d0, d1);
        // |u~|, mean(u) and h interpolated at each lane's delay: one row of `aux` per end
        // of the cell, then columns to quantities.
        let (ja, ta) = (indices(j), to_array(t));
        assert_eq!(self.aux.len(), self.n_fine);
        let mut rows = [zero; 4];
        for (l, r) in rows.iter_mut().enumerate() {
            // SAFETY: j is in 0..=n_fine - 2 (clamped by the caller): rows j and j + 1 of
            // `aux` (n_fine rows, asserted) exist.
            debug_assert!(ja[l] + 1 < self.n_fine);
            let p = self.aux.as_ptr().add(ja[l]).cast::<f64>();
            let (lo, hi) = (_mm256_loadu_pd(p), _mm256_loadu_pd(p.add(4)));
            *r = _mm256_add_pd(lo, _mm256_mul_pd(splat(ta[l]), _mm256_sub_pd(hi, lo)));
        }
        let [norm, mean_u, info, _] = transpose(rows);
        let g = simd::hermite(g0, g1, d0, d1, t);
        let tau = _mm256_add_pd(
            splat(self.tau0),
            _mm256_mul_pd(_mm256_add_pd(j, t), splat(self.step)),
        );
        let positive = _mm256_and_pd(
            _mm256_cmp_pd::<_CMP_GT_OQ>(g, zero),
            _mm256_cmp_pd::<_CMP_GT_OQ>(norm, zero),
        );
        let mut no_signal = _mm256_xor_pd(positive, all_lanes());
        let a = _mm256_div_pd(g, norm);
        let b = match self.offset {
            Offset::Free => _mm256_sub_pd(mean, _mm256_mul_pd(a, mean_u)),
            Offset::Zero => zero,
        };
        let dof = self.m - self.offset.unknowns();
        let (s, threshold) = match sigma {
            // SAFETY: one sigma per lane, LANES values.
            Some(s) => (Some(_mm256_loadu_pd(s[..4].as_ptr())), self.known_threshold),
            None if dof > 0 => (
                Some(_mm256_sqrt_pd(_mm256_div_pd(
                    self.residual_of_fit_lanes::<MP>(lanes_buf, (&ja, t, g), energy, found),
                    splat(dof as f64),
                ))),
                self.residual_threshold,
            ),
            None => (None, f64::INFINITY),
        };
        let (crlb, crlb_known) = match s {
            Some(s) => {
                // Not g >= threshold sigma, NaN included, as the per-pixel finish has it.
                no_signal = _mm256_or_pd(
                    no_signal,
                    _mm256_cmp_pd::<_CMP_NGE_UQ>(g, _mm256_mul_pd(splat(threshold), s)),
                );
                // At the gain's lower confidence bound, as the per-pixel finish has it.
                let a_low = _mm256_div_pd(
                    _mm256_sub_pd(g, _mm256_mul_pd(splat(self.gain_margin), s)),
                    norm,
                );
                let crlb = _mm256_mul_pd(
                    _mm256_div_pd(s, _mm256_mul_pd(a_low, _mm256_sqrt_pd(info))),
                    splat(SPEED_OF_LIGHT),
                );
                let z = _mm256_sub_pd(crlb, crlb);
                let finite = _mm256_cmp_pd::<_CMP_EQ_OQ>(z, z);
                // A bound wider than a guess spread over the window: no usable signal.
                no_signal = _mm256_or_pd(
                    no_signal,
                    _mm256_and_pd(
                        finite,
                        _mm256_cmp_pd::<_CMP_GT_OQ>(crlb, splat(self.uninformative_m)),
                    ),
                );
                (crlb, finite)
            }
            None => (zero, zero),
        };
        // The fit test, sigma known: a residual beyond the chi^2 threshold (in sigma^2) is
        // a pixel no single echo explains.
        let mixed = match (sigma, s) {
            (Some(_), Some(s)) if self.fit_threshold.is_finite() => {
                let r = self.residual_of_fit_lanes::<MP>(lanes_buf, (&ja, t, g), energy, found);
                let limit = _mm256_mul_pd(splat(self.fit_threshold), _mm256_mul_pd(s, s));
                _mm256_andnot_pd(no_signal, _mm256_cmp_pd::<_CMP_GT_OQ>(r, limit))
            }
            _ => zero,
        };
        let outside = _mm256_or_pd(
            _mm256_cmp_pd::<_CMP_LT_OQ>(tau, splat(self.inside.0)),
            _mm256_cmp_pd::<_CMP_GT_OQ>(tau, splat(self.inside.1)),
        );
        // The frame's conventions (`LaneResults::set`): a pixel without signal has gain and
        // offset 0; path and bound are NaN unless the pixel is valid.
        let nan = splat(f64::NAN);
        let bad = _mm256_or_pd(_mm256_or_pd(no_signal, outside), mixed);
        let valid = _mm256_andnot_pd(bad, all_lanes());
        let crlb = _mm256_blendv_pd(nan, crlb, _mm256_and_pd(valid, crlb_known));
        let path = _mm256_blendv_pd(nan, _mm256_mul_pd(tau, splat(SPEED_OF_LIGHT)), valid);
        _mm256_storeu_pd(out.path_m.as_mut_ptr(), path);
        _mm256_storeu_pd(out.amplitude.as_mut_ptr(), _mm256_andnot_pd(no_signal, a));
        _mm256_storeu_pd(out.offset.as_mut_ptr(), _mm256_andnot_pd(no_signal, b));
        _mm256_storeu_pd(out.crlb_m.as_mut_ptr(), crlb);
        let (no_signal, outside) = (_mm256_movemask_pd(no_signal), _mm256_movemask_pd(outside));
        let mixed = _mm256_movemask_pd(mixed);
        for (l, v) in out.validity.iter_mut().enumerate() {
            *v = if no_signal & (1 << l) != 0 {
                Validity::NoSignal as u8
            } else if mixed & (1 << l) != 0 {
                Validity::Mixed as u8
            } else if outside & (1 << l) != 0 {
                Validity::PeakOutsideWindow as u8
            } else {
                Validity::Valid as u8
            };
        }
    }
}
