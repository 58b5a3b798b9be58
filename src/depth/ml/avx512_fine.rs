//! Eight pixels' fine search in AVX-512 vectors: [`MlPlan::fine_lanes`] with twice the
//! lanes, for the wide path ([`MlPlan::estimate_wide`]).
//!
//! The fine search is a chain of dependent steps per pixel (a dot product, a division, a
//! comparison, the next row), so four lanes leave a core waiting on latencies; eight give
//! it twice the independent work per step, and each step's decisions cost the same
//! instructions for eight pixels as for four. Each pixel's dot products are still summed
//! four samples to a vector in sample order and reduced as the lanes reduce them, and
//! every other operation is the lanes' own, so the results are the four-lane path's bit
//! for bit.

#![cfg(target_arch = "x86_64")]

use super::avx2::{v, Lane, LaneStart, PixelResults};
use super::simd;
use super::{MlPlan, Offset, Validity};
use std::arch::x86_64::*;

/// Lanes of the eight-pixel fine search.
pub(super) const LANES8: usize = 8;

impl MlPlan {
    /// The fine search of eight lanes from their coarse maxima (`s`), on their centred
    /// samples (each lane's first Mp values of `lanes_buf`, a stride of
    /// [`MlPlan::pixel_scratch_len`] apart) with means `mean` and energies `energy`; as
    /// [`MlPlan::fine_lanes`].
    #[target_feature(enable = "avx512f,avx2,fma")]
    pub(super) unsafe fn fine_lanes8<const MP: usize>(
        &self,
        s: &LaneStart<LANES8>,
        mean: __m512d,
        energy: __m512d,
        lanes_buf: &mut [f64],
        sigma: Option<&[f64]>,
        out: &mut PixelResults<LANES8>,
    ) {
        use super::FAST_STEPS;
        use w::*;
        let (mp, ps) = (self.padded::<MP>(), self.pixel_scratch_len());
        assert!(lanes_buf.len() >= LANES8 * ps);
        let last = (self.n_fine - 1) as f64;
        let LaneStart {
            lane,
            early,
            gm,
            g0,
            gp,
            best,
            start,
            cand,
        } = *s;
        let mut found_bits = 0u32;
        let mut active: __mmask8 = 0;
        for (l, s) in lane.iter().enumerate() {
            active |= u8::from(*s == Lane::Fast) << l;
        }
        if active != 0 {
            // The parabola through the three coarse values predicts the fine cell.
            let zero = _mm512_setzero_pd();
            let (gm, g0, gp) = (load(&gm), load(&g0), load(&gp));
            let curv = _mm512_add_pd(_mm512_sub_pd(gm, _mm512_mul_pd(splat(2.0), g0)), gp);
            let concave = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(curv, zero);
            let off = clamp(
                _mm512_div_pd(_mm512_mul_pd(splat(0.5), _mm512_sub_pd(gm, gp)), curv),
                -1.0,
                1.0,
            );
            let off = _mm512_maskz_mov_pd(concave, self.fix_offset_lanes8(&cand, off));
            let mut j = clamp(
                floor(_mm512_add_pd(
                    load(&best),
                    _mm512_mul_pd(off, splat(self.coarse as f64)),
                )),
                0.0,
                last - 1.0,
            );
            j = _mm512_maskz_mov_pd(active, j);
            // Secant steps on g' in lockstep until every lane has its cell (d0 >= 0 > d1).
            let mut found: __mmask8 = 0;
            let mut q = [zero; 4];
            for _ in 0..FAST_STEPS {
                q = self.gd2_lanes8::<MP>(lanes_buf, j);
                let [_, dj0, _, dj1] = q;
                let cell = _mm512_cmp_pd_mask::<_CMP_GE_OQ>(dj0, zero)
                    & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(dj1, zero);
                found |= active & cell;
                let still = !cell & active;
                let slope = _mm512_sub_pd(dj1, dj0);
                let convex = _mm512_cmp_pd_mask::<_CMP_GE_OQ>(slope, zero);
                let next = clamp(
                    floor(_mm512_sub_pd(j, _mm512_div_pd(dj0, slope))),
                    0.0,
                    last - 1.0,
                );
                let stuck = _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(next, j);
                active = !(convex | stuck) & still;
                j = _mm512_mask_blend_pd(active, j, next);
                if active == 0 {
                    break;
                }
            }
            found_bits = found as u32;
            if found != 0 {
                self.finish_lanes8::<MP>(q, j, (mean, energy, found), lanes_buf, sigma, out);
            }
        }
        self.off_path_lanes(
            &lane,
            found_bits,
            &early,
            &start,
            to_array(mean),
            lanes_buf,
            mp,
            sigma,
            out,
        );
    }

    /// [`MlPlan::fix_offset`] per lane, for lane l's candidate `cand[l]`.
    #[target_feature(enable = "avx512f,avx2,fma")]
    #[inline]
    pub(super) unsafe fn fix_offset_lanes8(&self, cand: &[usize; LANES8], x: __m512d) -> __m512d {
        let rows = cand.map(|c| _mm256_loadu_pd(self.start_fit[c].as_ptr()));
        let [a0, a1, a2, a3] = v::transpose([rows[0], rows[1], rows[2], rows[3]]);
        let [b0, b1, b2, b3] = v::transpose([rows[4], rows[5], rows[6], rows[7]]);
        let [a0, a1, a2, a3] = [(a0, b0), (a1, b1), (a2, b2), (a3, b3)].map(|(a, b)| w::join(a, b));
        let p = _mm512_add_pd(a2, _mm512_mul_pd(x, a3));
        let p = _mm512_add_pd(a1, _mm512_mul_pd(x, p));
        let p = _mm512_add_pd(a0, _mm512_mul_pd(x, p));
        w::clamp(p, -1.0, 1.0)
    }

    /// g and g' (per fine step) at fine points j and j + 1 of each lane, as
    /// [`MlPlan::gd2_lanes`] sums them: [g(j), g'(j), g(j + 1), g'(j + 1)] across the lanes.
    #[target_feature(enable = "avx512f,avx2,fma")]
    #[inline]
    unsafe fn gd2_lanes8<const MP: usize>(&self, lanes_buf: &[f64], j: __m512d) -> [__m512d; 4] {
        let (mp, ps) = (self.padded::<MP>(), self.pixel_scratch_len());
        let idx = w::indices(j);
        let stride = 2 * mp;
        assert!(lanes_buf.len() >= LANES8 * ps && self.fine.len() == self.n_fine * stride);
        let mut acc = [[_mm256_setzero_pd(); 4]; LANES8];
        for (l, a) in acc.iter_mut().enumerate() {
            // SAFETY: every lane's j is in 0..=n_fine - 2 (clamped by the caller), so rows j
            // and j + 1 are inside the table; the lane's samples are inside `lanes_buf`.
            debug_assert!(idx[l] + 1 < self.n_fine);
            let pr = self.fine.as_ptr().add(idx[l] * stride);
            let pm = lanes_buf.as_ptr().add(l * ps);
            *a = v::fine_row_dots(pr, pm, mp);
        }
        let h = |q: usize| {
            w::join(
                v::hsum4([acc[0][q], acc[1][q], acc[2][q], acc[3][q]]),
                v::hsum4([acc[4][q], acc[5][q], acc[6][q], acc[7][q]]),
            )
        };
        [h(0), h(1), h(2), h(3)]
    }

    /// [`MlPlan::residual_lanes`] for eight lanes.
    #[target_feature(enable = "avx512f,avx2,fma")]
    unsafe fn residual_lanes8<const MP: usize>(
        &self,
        lanes_buf: &[f64],
        j: &[usize; LANES8],
        t: __m512d,
        g: __m512d,
    ) -> __m512d {
        let (mp, ps) = (self.padded::<MP>(), self.pixel_scratch_len());
        let wt = simd::hermite_weights(t).map(|x| w::to_array(x));
        let ga = w::to_array(g);
        let mut acc = [_mm256_setzero_pd(); LANES8];
        for (l, a) in acc.iter_mut().enumerate() {
            // SAFETY: as for `gd2_lanes8`.
            debug_assert!(j[l] + 1 < self.n_fine && lanes_buf.len() >= LANES8 * ps);
            let pr = self.fine.as_ptr().add(j[l] * 2 * mp);
            let pm = lanes_buf.as_ptr().add(l * ps);
            let h = [0, 1, 2, 3].map(|q| v::splat(wt[q][l]));
            *a = v::residual_row(pr, pm, h, v::splat(ga[l]), mp);
        }
        w::join(
            v::hsum4([acc[0], acc[1], acc[2], acc[3]]),
            v::hsum4([acc[4], acc[5], acc[6], acc[7]]),
        )
    }

    /// [`MlPlan::gram_lanes`] for eight lanes.
    #[target_feature(enable = "avx512f,avx2,fma")]
    #[inline]
    unsafe fn gram_lanes8(&self, ja: &[usize; LANES8]) -> [__m512d; 10] {
        let lo = self.gram_lanes(&[ja[0], ja[1], ja[2], ja[3]]);
        let hi = self.gram_lanes(&[ja[4], ja[5], ja[6], ja[7]]);
        std::array::from_fn(|e| w::join(lo[e], hi[e]))
    }

    /// [`MlPlan::residual_of_fit_lanes`] for eight lanes.
    #[target_feature(enable = "avx512f,avx2,fma")]
    #[inline]
    unsafe fn residual_of_fit_lanes8<const MP: usize>(
        &self,
        lanes_buf: &[f64],
        (ja, t, g): (&[usize; LANES8], __m512d, __m512d),
        energy: __m512d,
        found: __mmask8,
    ) -> __m512d {
        let w = simd::hermite_weights(t);
        let closed = simd::residual_closed(energy, g, w, self.gram_lanes8(ja));
        let ok = _mm512_cmp_pd_mask::<_CMP_GE_OQ>(
            closed,
            _mm512_mul_pd(w::splat(super::CLOSED_MIN), energy),
        );
        let direct = !ok & found;
        if direct == 0 {
            return closed;
        }
        _mm512_mask_blend_pd(
            direct,
            closed,
            self.residual_lanes8::<MP>(lanes_buf, ja, t, g),
        )
    }

    /// [`MlPlan::finish_lanes`] for eight lanes.
    #[target_feature(enable = "avx512f,avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn finish_lanes8<const MP: usize>(
        &self,
        [g0, d0, g1, d1]: [__m512d; 4],
        j: __m512d,
        (mean, energy, found): (__m512d, __m512d, __mmask8),
        lanes_buf: &[f64],
        sigma: Option<&[f64]>,
        out: &mut PixelResults<LANES8>,
    ) {
        use pptof_base::units::SPEED_OF_LIGHT;
        use w::*;
        let zero = _mm512_setzero_pd();
        let t = simd::hermite_argmax(g0, g1, d0, d1);
        // |u~|, mean(u) and h interpolated at each lane's delay, as the lanes do it.
        let (ja, ta) = (indices(j), to_array(t));
        assert_eq!(self.aux.len(), self.n_fine);
        let mut rows = [_mm256_setzero_pd(); LANES8];
        for (l, r) in rows.iter_mut().enumerate() {
            // SAFETY: j is in 0..=n_fine - 2 (clamped by the caller): rows j and j + 1 of
            // `aux` (n_fine rows, asserted) exist.
            debug_assert!(ja[l] + 1 < self.n_fine);
            let p = self.aux.as_ptr().add(ja[l]).cast::<f64>();
            let (lo, hi) = (_mm256_loadu_pd(p), _mm256_loadu_pd(p.add(4)));
            *r = _mm256_add_pd(lo, _mm256_mul_pd(v::splat(ta[l]), _mm256_sub_pd(hi, lo)));
        }
        let [n0, u0, i0, _] = v::transpose([rows[0], rows[1], rows[2], rows[3]]);
        let [n1, u1, i1, _] = v::transpose([rows[4], rows[5], rows[6], rows[7]]);
        let (norm, mean_u, info) = (join(n0, n1), join(u0, u1), join(i0, i1));
        let g = simd::hermite(g0, g1, d0, d1, t);
        let tau = _mm512_add_pd(
            splat(self.tau0),
            _mm512_mul_pd(_mm512_add_pd(j, t), splat(self.step)),
        );
        let positive = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(g, zero)
            & _mm512_cmp_pd_mask::<_CMP_GT_OQ>(norm, zero);
        let mut no_signal = !positive;
        let a = _mm512_div_pd(g, norm);
        let b = match self.offset {
            Offset::Free => _mm512_sub_pd(mean, _mm512_mul_pd(a, mean_u)),
            Offset::Zero => zero,
        };
        let dof = self.m - self.offset.unknowns();
        let (s, threshold) = match sigma {
            Some(s) => (
                Some(_mm512_loadu_pd(s[..LANES8].as_ptr())),
                self.known_threshold,
            ),
            None if dof > 0 => (
                Some(_mm512_sqrt_pd(_mm512_div_pd(
                    self.residual_of_fit_lanes8::<MP>(lanes_buf, (&ja, t, g), energy, found),
                    splat(dof as f64),
                ))),
                self.residual_threshold,
            ),
            None => (None, f64::INFINITY),
        };
        let (crlb, crlb_known) = match s {
            Some(s) => {
                // Not g >= threshold sigma, NaN included, as the per-pixel finish has it.
                no_signal |=
                    _mm512_cmp_pd_mask::<_CMP_NGE_UQ>(g, _mm512_mul_pd(splat(threshold), s));
                // At the gain's lower confidence bound, as the per-pixel finish has it.
                let a_low = _mm512_div_pd(
                    _mm512_sub_pd(g, _mm512_mul_pd(splat(self.gain_margin), s)),
                    norm,
                );
                let crlb = _mm512_mul_pd(
                    _mm512_div_pd(s, _mm512_mul_pd(a_low, _mm512_sqrt_pd(info))),
                    splat(SPEED_OF_LIGHT),
                );
                let z = _mm512_sub_pd(crlb, crlb);
                let finite = _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(z, z);
                // A bound wider than a guess spread over the window: no usable signal.
                no_signal |=
                    finite & _mm512_cmp_pd_mask::<_CMP_GT_OQ>(crlb, splat(self.uninformative_m));
                (crlb, finite)
            }
            None => (zero, 0),
        };
        // The fit test, sigma known, as the lanes make it.
        let mixed = match (sigma, s) {
            (Some(_), Some(s)) if self.fit_threshold.is_finite() => {
                let r = self.residual_of_fit_lanes8::<MP>(lanes_buf, (&ja, t, g), energy, found);
                let limit = _mm512_mul_pd(splat(self.fit_threshold), _mm512_mul_pd(s, s));
                !no_signal & _mm512_cmp_pd_mask::<_CMP_GT_OQ>(r, limit)
            }
            _ => 0,
        };
        let outside = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(tau, splat(self.inside.0))
            | _mm512_cmp_pd_mask::<_CMP_GT_OQ>(tau, splat(self.inside.1));
        let nan = splat(f64::NAN);
        let valid = !(no_signal | outside | mixed);
        let crlb = _mm512_mask_blend_pd(valid & crlb_known, nan, crlb);
        let path = _mm512_mask_blend_pd(valid, nan, _mm512_mul_pd(tau, splat(SPEED_OF_LIGHT)));
        _mm512_storeu_pd(out.path_m.as_mut_ptr(), path);
        _mm512_storeu_pd(
            out.amplitude.as_mut_ptr(),
            _mm512_maskz_mov_pd(!no_signal, a),
        );
        _mm512_storeu_pd(out.offset.as_mut_ptr(), _mm512_maskz_mov_pd(!no_signal, b));
        _mm512_storeu_pd(out.crlb_m.as_mut_ptr(), crlb);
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

/// Eight-lane helpers; every function here needs AVX-512F. Each is the lanes' helper of the
/// same name (`super::avx2::v`) at twice the width; the Hermite step shared by both widths
/// is in `super::simd`.
pub(super) mod w {
    use super::LANES8;
    use std::arch::x86_64::*;

    #[inline(always)]
    pub unsafe fn splat(x: f64) -> __m512d {
        _mm512_set1_pd(x)
    }

    #[inline(always)]
    pub unsafe fn load(a: &[f64; LANES8]) -> __m512d {
        _mm512_loadu_pd(a.as_ptr())
    }

    #[inline(always)]
    pub unsafe fn to_array(x: __m512d) -> [f64; LANES8] {
        let mut a = [0.0; LANES8];
        _mm512_storeu_pd(a.as_mut_ptr(), x);
        a
    }

    /// Four lanes and four more as one vector.
    #[inline(always)]
    pub unsafe fn join(lo: __m256d, hi: __m256d) -> __m512d {
        _mm512_insertf64x4::<1>(_mm512_castpd256_pd512(lo), hi)
    }

    #[inline(always)]
    pub unsafe fn clamp(x: __m512d, lo: f64, hi: f64) -> __m512d {
        _mm512_max_pd(_mm512_min_pd(x, splat(hi)), splat(lo))
    }

    /// Round towards minus infinity (`_mm256_floor_pd`'s rounding, no exceptions).
    #[inline(always)]
    pub unsafe fn floor(x: __m512d) -> __m512d {
        _mm512_roundscale_pd::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(x)
    }

    /// The lanes' fine indices (exact non-negative integers held as f64).
    #[inline(always)]
    pub unsafe fn indices(j: __m512d) -> [usize; LANES8] {
        let mut k = [0i32; LANES8];
        _mm256_storeu_si256(k.as_mut_ptr().cast(), _mm512_cvttpd_epi32(j));
        k.map(|x| x as usize)
    }
}
