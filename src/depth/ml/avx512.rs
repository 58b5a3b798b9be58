//! Sixteen pixels' coarse search in AVX-512 vectors, read straight from a sweep's
//! single-precision planes, then the four-lane fine search ([`MlPlan::fine_lanes`]) for
//! the pixels it leaves.
//!
//! The coarse search is most of the per-pixel work that does not depend on where a pixel's
//! peak is: K sums of M products, the mean, the energy, the first maximum and the no-signal
//! test. With the pixels in the lanes of 512-bit vectors, plane i of the sweep is already
//! sample i of sixteen pixels (no transposition), each table value is one broadcast
//! operand of a fused multiply-add for all sixteen, and every decision is a mask. The
//! pixels the coarse search decides (non-finite input, no signal) are finished here; the
//! others go on, four at a time and without gaps, to the fine search of the lanes.
//!
//! Every operation is the one [`MlPlan::estimate_lanes`] does, in the same order (the
//! sums of each candidate over the samples in sample order, in single precision; mean,
//! centring and energy in double precision), so the results are those of the four-lane
//! path bit for bit, and those of [`MlPlan::estimate`] to rounding.

use super::avx2::{gather_lanes_f32, LaneResults, PixelResults, LANES};
#[cfg(target_arch = "x86_64")]
use super::avx2::{Lane, LaneStart};
#[cfg(target_arch = "x86_64")]
use super::avx512_fine::LANES8;
use super::{MlPlan, Validity};

/// Pixels per call of [`MlPlan::estimate_wide`].
pub const WIDE: usize = 16;

/// How far ahead in a plane the wide search prefetches, samples: four blocks of [`WIDE`]
/// (one 64-byte line of each plane per block).
const PREFETCH_AHEAD: usize = 4 * WIDE;

/// The results of [`MlPlan::estimate_wide`].
pub type WideResults = PixelResults<WIDE>;

impl WideResults {
    /// Store lane `q` of `lanes` as pixel `k`.
    #[inline(always)]
    fn set_from<const N: usize>(&mut self, k: usize, lanes: &PixelResults<N>, q: usize) {
        self.path_m[k] = lanes.path_m[q];
        self.amplitude[k] = lanes.amplitude[q];
        self.offset[k] = lanes.offset[q];
        self.crlb_m[k] = lanes.crlb_m[q];
        self.validity[k] = lanes.validity[q];
    }
}

impl MlPlan {
    /// Whether [`MlPlan::estimate_wide`] runs in AVX-512 vectors on this CPU (else it runs
    /// [`MlPlan::estimate_lanes`] four pixels at a time, with the same results).
    pub fn wide_in_vectors(&self) -> bool {
        self.avx512
    }

    /// The same plan with the AVX-512 path of [`MlPlan::estimate_wide`] off (`false`) or
    /// back on where the CPU has it (`true`): for comparing the two paths.
    pub fn with_wide_vectors(mut self, on: bool) -> MlPlan {
        self.avx512 = on && super::kernel::avx512_available();
        self
    }

    /// The scratch [`MlPlan::estimate_wide`] uses beyond the lanes': sixteen pixels'
    /// centred samples (Mp rows, double precision), the same in single precision (Mp
    /// rows), their coarse sums (Kp rows), and eight lanes' scratch for the fine search.
    pub(super) fn wide_scratch_len(&self) -> usize {
        WIDE * self.mp + WIDE / 2 * (self.mp + self.coarse_padded) + 8 * self.pixel_scratch_len()
    }

    /// Estimate the [`WIDE`] pixels `p..p + WIDE` of a sweep of single-precision planes
    /// (`pixels` values each, the plan's delay order). `sigma` and the results are as for
    /// [`MlPlan::estimate`]; `scratch` holds at least [`MlPlan::scratch_len`] values.
    pub fn estimate_wide(
        &self,
        planes: &[f32],
        pixels: usize,
        p: usize,
        sigma: Option<&[f64]>,
        scratch: &mut [f64],
        out: &mut WideResults,
    ) {
        assert!(p + WIDE <= pixels && planes.len() >= self.m * pixels);
        assert!(scratch.len() >= self.scratch_len(), "scratch too short");
        #[cfg(target_arch = "x86_64")]
        {
            if self.avx512 {
                // SAFETY: `avx512` is set only when the CPU reports AVX-512F, AVX2 and FMA;
                // the reads are planes[i pixels + p..][..WIDE] for i < M, inside `planes` by
                // the assertion.
                unsafe {
                    match self.m {
                        4 => self.estimate_wide_avx512::<4>(planes, pixels, p, sigma, scratch, out),
                        8 => self.estimate_wide_avx512::<8>(planes, pixels, p, sigma, scratch, out),
                        12 => {
                            self.estimate_wide_avx512::<12>(planes, pixels, p, sigma, scratch, out)
                        }
                        16 => {
                            self.estimate_wide_avx512::<16>(planes, pixels, p, sigma, scratch, out)
                        }
                        20 => {
                            self.estimate_wide_avx512::<20>(planes, pixels, p, sigma, scratch, out)
                        }
                        24 => {
                            self.estimate_wide_avx512::<24>(planes, pixels, p, sigma, scratch, out)
                        }
                        32 => {
                            self.estimate_wide_avx512::<32>(planes, pixels, p, sigma, scratch, out)
                        }
                        _ => self.estimate_wide_avx512::<0>(planes, pixels, p, sigma, scratch, out),
                    }
                }
                return;
            }
        }
        let (work, rest) = scratch.split_at_mut(self.lanes_scratch_len());
        let samples = &mut rest[..self.m * LANES];
        let mut lanes = LaneResults::default();
        for q in 0..WIDE / LANES {
            gather_lanes_f32(planes, pixels, p + q * LANES, samples);
            let sigma = sigma.map(|s| &s[q * LANES..(q + 1) * LANES]);
            self.estimate_lanes(samples, sigma, work, &mut lanes);
            for l in 0..LANES {
                out.set_from(q * LANES + l, &lanes, l);
            }
        }
    }

    /// Length: one kernel whose vectors stay in registers from the planes' loads to the
    /// lanes' hand-off; split, the compiler spills them across the calls.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    unsafe fn estimate_wide_avx512<const MP: usize>(
        &self,
        planes: &[f32],
        pixels: usize,
        p: usize,
        sigma: Option<&[f64]>,
        scratch: &mut [f64],
        out: &mut WideResults,
    ) {
        use super::Offset;
        use std::arch::x86_64::*;

        let mp = self.padded::<MP>();
        let n = if MP == 0 { self.m } else { MP };
        let (ps, kp, kc) = (
            self.pixel_scratch_len(),
            self.coarse_padded,
            self.coarse_index.len(),
        );
        let wide = &mut scratch[self.lanes_scratch_len()..][..self.wide_scratch_len()];
        let (lanes_buf, wide) = wide.split_at_mut(LANES8 * ps);
        // t64: row i = sample i of the sixteen pixels (double precision, Mp rows); t32: the
        // same in single precision; sums: row k = candidate k's g of the sixteen.
        let (t64, wide) = wide.split_at_mut(WIDE * mp);
        let (t32, sums) = wide.split_at_mut(WIDE / 2 * mp);
        let (t64, t32, sums) = (
            t64.as_mut_ptr(),
            t32.as_mut_ptr().cast::<f32>(),
            sums.as_mut_ptr().cast::<f32>(),
        );
        let src = planes.as_ptr().add(p);

        // Samples in double precision: non-finite lanes flagged, the mean as the lanes
        // take it (a sum in sample order, then one division).
        let zero = _mm512_setzero_pd();
        let (mut s0, mut s1) = (zero, zero);
        let (mut bad0, mut bad1): (__mmask8, __mmask8) = (0, 0);
        for i in 0..n {
            let row = src.add(i * pixels);
            // A later block's line of this plane, requested now: sixteen planes a frame
            // apart are more streams than the hardware prefetchers follow ahead.
            _mm_prefetch::<_MM_HINT_T0>(row.wrapping_add(PREFETCH_AHEAD).cast::<i8>());
            let x0 = _mm512_cvtps_pd(_mm256_loadu_ps(row));
            let x1 = _mm512_cvtps_pd(_mm256_loadu_ps(row.add(8)));
            bad0 |= _mm512_cmp_pd_mask::<_CMP_UNORD_Q>(_mm512_sub_pd(x0, x0), zero);
            bad1 |= _mm512_cmp_pd_mask::<_CMP_UNORD_Q>(_mm512_sub_pd(x1, x1), zero);
            s0 = _mm512_add_pd(s0, x0);
            s1 = _mm512_add_pd(s1, x1);
            _mm512_storeu_pd(t64.add(i * WIDE), x0);
            _mm512_storeu_pd(t64.add(i * WIDE + 8), x1);
        }
        let (mean0, mean1) = match self.offset {
            Offset::Free => {
                let k = _mm512_set1_pd(n as f64);
                (_mm512_div_pd(s0, k), _mm512_div_pd(s1, k))
            }
            Offset::Zero => (zero, zero),
        };
        // Centred (non-finite lanes zeroed), their energy, and the single-precision copy
        // for the coarse sums; rows M..Mp zero.
        let (mut e0, mut e1) = (zero, zero);
        for i in 0..mp {
            let (t0, t1) = if i < n {
                let x0 = _mm512_loadu_pd(t64.add(i * WIDE));
                let x1 = _mm512_loadu_pd(t64.add(i * WIDE + 8));
                let t0 = _mm512_maskz_sub_pd(!bad0, x0, mean0);
                let t1 = _mm512_maskz_sub_pd(!bad1, x1, mean1);
                e0 = _mm512_add_pd(e0, _mm512_mul_pd(t0, t0));
                e1 = _mm512_add_pd(e1, _mm512_mul_pd(t1, t1));
                (t0, t1)
            } else {
                (zero, zero)
            };
            _mm512_storeu_pd(t64.add(i * WIDE), t0);
            _mm512_storeu_pd(t64.add(i * WIDE + 8), t1);
            _mm256_storeu_ps(t32.add(i * WIDE), _mm512_cvtpd_ps(t0));
            _mm256_storeu_ps(t32.add(i * WIDE + 8), _mm512_cvtpd_ps(t1));
        }

        // The coarse sums: sixteen candidates at a time in registers, each table value one
        // broadcast operand.
        let blocks = kp / super::COARSE_BLOCK;
        assert_eq!(self.coarse_t32.len(), blocks * mp * super::COARSE_BLOCK);
        let table = self.coarse_t32.as_ptr();
        let mut b = 0;
        while b < blocks {
            if blocks - b == 1 {
                coarse_rows::<1>(mp, t32, table.add(b * mp * super::COARSE_BLOCK), sums, b);
            } else {
                coarse_rows::<2>(mp, t32, table.add(b * mp * super::COARSE_BLOCK), sums, b);
            }
            b += 2;
        }

        // The first maximum over the candidates (strictly greater replaces, so the first of
        // equal values stays, as in the lanes) with its neighbours and index.
        let mut best = _mm512_set1_ps(f32::NEG_INFINITY);
        let (mut below, mut above) = (_mm512_setzero_ps(), _mm512_setzero_ps());
        let mut index = _mm512_setzero_si512();
        for k in 0..kp {
            let g = _mm512_loadu_ps(sums.add(k * WIDE));
            let gt = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(g, best);
            best = _mm512_mask_mov_ps(best, gt, g);
            index = _mm512_mask_mov_epi32(index, gt, _mm512_set1_epi32(k as i32));
            if k > 0 {
                below = _mm512_mask_mov_ps(below, gt, _mm512_loadu_ps(sums.add((k - 1) * WIDE)));
            }
            if k + 1 < kp {
                above = _mm512_mask_mov_ps(above, gt, _mm512_loadu_ps(sums.add((k + 1) * WIDE)));
            }
        }

        // Decisions, in double precision as the lanes make them: dark (zero energy), no
        // positive maximum, or surely below the detection threshold.
        let g0 = _mm512_cvtps_pd(_mm512_castps512_ps256(best));
        let g1 = _mm512_cvtps_pd(_mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(
            _mm512_castps_pd(best),
        )));
        let no_signal = |g: __m512d, e: __m512d, half: usize| -> __mmask8 {
            let norm = _mm512_sqrt_pd(e);
            let dark = _mm512_cmp_pd_mask::<_CMP_EQ_OQ>(e, zero);
            let not_positive = _mm512_cmp_pd_mask::<_CMP_LE_OQ>(g, zero);
            let bound = _mm512_add_pd(g, _mm512_mul_pd(_mm512_set1_pd(self.coarse_slack), norm));
            let below = match sigma {
                Some(s) => {
                    let s = _mm512_loadu_pd(s[half * 8..half * 8 + 8].as_ptr());
                    let t = _mm512_mul_pd(_mm512_set1_pd(self.known_threshold), s);
                    _mm512_cmp_pd_mask::<_CMP_LT_OQ>(bound, t)
                }
                None => match self.no_signal_ratio {
                    Some(r) => _mm512_cmp_pd_mask::<_CMP_LT_OQ>(
                        bound,
                        _mm512_mul_pd(_mm512_set1_pd(r), norm),
                    ),
                    None => 0,
                },
            };
            dark | not_positive | below
        };
        let bad = u32::from(bad0) | u32::from(bad1) << 8;
        let quiet = u32::from(no_signal(g0, e0, 0)) | u32::from(no_signal(g1, e1, 1)) << 8;

        // Decided pixels: the frame's conventions for results without numbers.
        *out = WideResults::default();
        let mut left = !(bad | quiet) & 0xffff;
        let mut k = bad;
        while k != 0 {
            out.validity[k.trailing_zeros() as usize] = Validity::NanInput as u8;
            k &= k - 1;
        }
        if left == 0 {
            return;
        }

        // The rest, eight at a time (four for the last few): each pixel's centred samples
        // gathered from its column of t64 into a lane's scratch, its coarse maximum into
        // the lanes' start.
        let mut g_best = [0f32; WIDE];
        let (mut g_below, mut g_above) = ([0f32; WIDE], [0f32; WIDE]);
        let mut idx = [0i32; WIDE];
        _mm512_storeu_ps(g_best.as_mut_ptr(), best);
        _mm512_storeu_ps(g_below.as_mut_ptr(), below);
        _mm512_storeu_ps(g_above.as_mut_ptr(), above);
        _mm512_storeu_epi32(idx.as_mut_ptr(), index);
        let (mut mean, mut energy) = ([0f64; WIDE], [0f64; WIDE]);
        _mm512_storeu_pd(mean.as_mut_ptr(), mean0);
        _mm512_storeu_pd(mean.as_mut_ptr().add(8), mean1);
        _mm512_storeu_pd(energy.as_mut_ptr(), e0);
        _mm512_storeu_pd(energy.as_mut_ptr().add(8), e1);
        let column = _mm256_setr_epi32(0, 16, 32, 48, 64, 80, 96, 112);
        let pb = lanes_buf.as_mut_ptr();
        while left != 0 {
            let mut start = LaneStart::<LANES8>::unused();
            let mut pixel = [0usize; LANES8];
            let (mut lane_mean, mut lane_energy) = ([0f64; LANES8], [0f64; LANES8]);
            let mut lane_sigma = [0f64; LANES8];
            let mut used = 0;
            while left != 0 && used < LANES8 {
                let k = left.trailing_zeros() as usize;
                left &= left - 1;
                // SAFETY: rows 0..Mp of column k of t64 (WIDE Mp values) and the first Mp
                // values of lane `used`'s scratch (LANES8 lanes); Mp is a multiple of four.
                let col = t64.add(k);
                let to = pb.add(used * ps);
                let mut i = 0;
                while i + 8 <= mp {
                    let x = _mm512_i32gather_pd::<8>(column, col.add(i * WIDE));
                    _mm512_storeu_pd(to.add(i), x);
                    i += 8;
                }
                if i < mp {
                    let x =
                        _mm256_i32gather_pd::<8>(col.add(i * WIDE), _mm256_castsi256_si128(column));
                    _mm256_storeu_pd(to.add(i), x);
                }
                let c = idx[k] as usize;
                start.start[used] = self.coarse_index[c];
                start.cand[used] = c;
                if c > 0 && c + 2 < kc {
                    start.lane[used] = Lane::Fast;
                    start.gm[used] = g_below[k] as f64;
                    start.g0[used] = g_best[k] as f64;
                    start.gp[used] = g_above[k] as f64;
                    start.best[used] = start.start[used] as f64;
                } else {
                    start.lane[used] = Lane::Fallback;
                }
                pixel[used] = k;
                lane_mean[used] = mean[k];
                lane_energy[used] = energy[k];
                if let Some(s) = sigma {
                    lane_sigma[used] = s[k];
                }
                used += 1;
            }
            if used > LANES {
                let mut lane_out = PixelResults::<LANES8>::default();
                let lane_mean = _mm512_loadu_pd(lane_mean.as_ptr());
                let lane_energy = _mm512_loadu_pd(lane_energy.as_ptr());
                self.fine_lanes8::<MP>(
                    &start,
                    lane_mean,
                    lane_energy,
                    lanes_buf,
                    sigma.map(|_| &lane_sigma[..]),
                    &mut lane_out,
                );
                for (q, &k) in pixel.iter().enumerate().take(used) {
                    out.set_from(k, &lane_out, q);
                }
            } else {
                let mut lane_out = LaneResults::default();
                let four = start.first::<LANES>();
                let lane_mean = _mm256_loadu_pd(lane_mean.as_ptr());
                let lane_energy = _mm256_loadu_pd(lane_energy.as_ptr());
                self.fine_lanes::<MP>(
                    &four,
                    lane_mean,
                    lane_energy,
                    lanes_buf,
                    sigma.map(|_| &lane_sigma[..]),
                    &mut lane_out,
                );
                for (q, &k) in pixel.iter().enumerate().take(used) {
                    out.set_from(k, &lane_out, q);
                }
            }
        }
    }
}

/// NB blocks of eight candidates from `table` (block b: Mp rows of eight) against sixteen
/// pixels' single-precision samples `t32` (Mp rows of sixteen): candidate c's sums to row
/// `first_block * 8 + c` of `sums`. Each candidate's sum runs over the samples in order,
/// one fused multiply-add per sample, as in the lanes' coarse pass.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn coarse_rows<const NB: usize>(
    mp: usize,
    t32: *const f32,
    table: *const f32,
    sums: *mut f32,
    first_block: usize,
) {
    use super::COARSE_BLOCK as B;
    use std::arch::x86_64::*;
    let mut a = [[_mm512_setzero_ps(); B]; NB];
    for i in 0..mp {
        let x = _mm512_loadu_ps(t32.add(i * WIDE));
        for (nb, ab) in a.iter_mut().enumerate() {
            let row = table.add((nb * mp + i) * B);
            for (c, acc) in ab.iter_mut().enumerate() {
                *acc = _mm512_fmadd_ps(x, _mm512_set1_ps(*row.add(c)), *acc);
            }
        }
    }
    for (nb, ab) in a.iter().enumerate() {
        for (c, acc) in ab.iter().enumerate() {
            _mm512_storeu_ps(sums.add(((first_block + nb) * B + c) * WIDE), *acc);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::depth::ml::avx2::tests::{agrees, pixel, plans, reference};

    /// Same bits, NaN equal to NaN.
    fn same(a: &WideResults, b: &WideResults) -> bool {
        let bits = |x: &[f64; WIDE]| x.map(f64::to_bits);
        a.validity == b.validity
            && bits(&a.path_m) == bits(&b.path_m)
            && bits(&a.amplitude) == bits(&b.amplitude)
            && bits(&a.offset) == bits(&b.offset)
            && bits(&a.crlb_m) == bits(&b.crlb_m)
    }

    /// Sixteen pixels of every kind (as the lanes' test makes them) read from a sweep's
    /// planes: the wide search gives the four-lane path's results bit for bit (on a CPU with
    /// AVX-512; elsewhere both are the lanes) and the per-pixel estimator's to rounding,
    /// for delay counts on and off the compiled sizes, both offsets, sigma known and not,
    /// and a window wide enough for more than 32 candidates.
    #[test]
    fn the_wide_search_agrees_with_the_lanes_and_the_per_pixel_estimator() {
        if !super::super::kernel::avx512_available() {
            println!(
                "no AVX-512F on this CPU: the wide search runs as the lanes, so only the \
                 per-pixel comparison tests something here (the bit-for-bit one is skipped)"
            );
        }
        let c = reference();
        let mut rng = pptof_base::rng::Rng::new(11);
        let (mut valid, mut decided) = (0, 0);
        let cases = [3, 4, 5, 8, 12, 13, 16, 24].map(|m| (m, 9e-9));
        let cases = cases.into_iter().chain([(16, 40e-9), (36, 12e-9)]);
        for (m, _, offset, delays, wide) in plans(&c, cases) {
            let lanes = wide.clone().with_wide_vectors(false);
            assert!(!lanes.wide_in_vectors());
            // Three blocks of sixteen pixels, each of a mixture of kinds; a pixel on
            // the planes' last column too.
            let pixels = 3 * WIDE + 5;
            let mut planes = vec![0f32; m * pixels];
            let mut rows = Vec::with_capacity(pixels);
            for round in 0..60 {
                for k in 0..pixels {
                    let kind = if round % 3 == 0 { 0 } else { round * 5 + k * 3 };
                    let x: Vec<f64> = pixel(kind, &delays, &c, &mut rng)
                        .iter()
                        .map(|&v| v as f32 as f64)
                        .collect();
                    for (i, &v) in x.iter().enumerate() {
                        planes[i * pixels + k] = v as f32;
                    }
                    rows.push(x);
                }
                // A sigma of each pixel's own (the noise model's), or the residual's.
                let per_pixel: Vec<f64> = (0..pixels).map(|k| 0.3 + 0.1 * (k % 7) as f64).collect();
                let mut s1 = vec![0.0; wide.scratch_len()];
                let mut s2 = vec![0.0; wide.scratch_len()];
                for p in [0, WIDE, 2 * WIDE, pixels - WIDE] {
                    let (mut a, mut b) = (WideResults::default(), WideResults::default());
                    let sigma = (round % 4 == 1).then_some(&per_pixel[p..p + WIDE]);
                    wide.estimate_wide(&planes, pixels, p, sigma, &mut s1, &mut a);
                    lanes.estimate_wide(&planes, pixels, p, sigma, &mut s2, &mut b);
                    assert!(same(&a, &b), "M = {m}, {offset:?}: {a:?} vs {b:?}");
                    for k in 0..WIDE {
                        let one = wide.estimate_local(&rows[p + k], sigma.map(|s| s[k]), &mut s2);
                        assert!(
                            agrees(&a, k, &one),
                            "M = {m}, {offset:?}: pixel {k} of {a:?} vs {one:?}"
                        );
                        let code = one.validity as u8;
                        valid += usize::from(code == Validity::Valid as u8);
                        decided += usize::from(code != Validity::Valid as u8);
                    }
                }
                rows.clear();
            }
        }
        assert!(
            valid > 10_000 && decided > 5_000,
            "{valid} valid, {decided} not"
        );
    }
}
