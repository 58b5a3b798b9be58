//! Four pixels estimated side by side: the same maximum-likelihood search as
//! [`MlPlan::estimate`], with the pixels in the lanes of AVX2 vectors.
//!
//! One pixel's search is a chain of dependent steps (coarse maximum, parabola, up to four
//! secant steps on g', the Hermite maximum, the finish), each waiting on a dot product, a
//! division or a branch, so a core runs it far below its throughput. Four pixels in
//! lockstep give it four independent chains and no data-dependent branches: every step
//! runs for all lanes, the lanes that have found their cell keep it, and the decisions are
//! masks. A lane that leaves the fast path (its coarse maximum at an end of the search
//! range, g not concave, or no cell after four steps) is finished by the per-pixel
//! estimator, so the results are those of [`MlPlan::estimate`] to rounding.

#[cfg(target_arch = "x86_64")]
use super::kernel::Avx2;
#[cfg(target_arch = "x86_64")]
use super::simd;
use super::{MlPlan, Offset, PixelEstimate, Validity};

mod finish;
#[cfg(test)]
pub(super) mod tests;
#[cfg(target_arch = "x86_64")]
pub(super) mod v;

/// Pixels per call of [`MlPlan::estimate_lanes`].
pub const LANES: usize = 4;

/// Lane-major samples of [`LANES`] consecutive pixels from p of a sweep of single-precision
/// planes, `pixels` values each: `dst[i * LANES + l]` = `planes[i * pixels + p + l]` for
/// every sample i of `dst.len() / LANES`.
#[inline]
pub fn gather_lanes_f32(planes: &[f32], pixels: usize, p: usize, dst: &mut [f64]) {
    let m = dst.len() / LANES;
    assert!(p + LANES <= pixels && planes.len() >= m * pixels);
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx") {
            // SAFETY: AVX is present; the reads are planes[i pixels + p..][..LANES] for i < m,
            // inside `planes` by the assertion, and the writes are inside `dst`.
            unsafe { gather_lanes_f32_avx(planes, pixels, p, dst) };
            return;
        }
    }
    for (i, d) in dst.chunks_exact_mut(LANES).enumerate() {
        let src: &[f32; LANES] = planes[i * pixels + p..][..LANES].try_into().expect("lanes");
        d.copy_from_slice(&src.map(f64::from));
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn gather_lanes_f32_avx(planes: &[f32], pixels: usize, p: usize, dst: &mut [f64]) {
    use std::arch::x86_64::*;
    let (src, out) = (planes.as_ptr().add(p), dst.as_mut_ptr());
    for i in 0..dst.len() / LANES {
        let x = _mm256_cvtps_pd(_mm_loadu_ps(src.add(i * pixels)));
        _mm256_storeu_pd(out.add(i * LANES), x);
    }
}

/// N pixels' results as a frame stores them: path and bound NaN unless the pixel is
/// valid (see [`crate::depth::frame::DepthFrame`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelResults<const N: usize> {
    /// Total path, metres.
    pub path_m: [f64; N],
    pub amplitude: [f64; N],
    pub offset: [f64; N],
    /// CRLB of the path, metres.
    pub crlb_m: [f64; N],
    /// [`Validity`] codes.
    pub validity: [u8; N],
}

/// The results of [`MlPlan::estimate_lanes`].
pub type LaneResults = PixelResults<LANES>;

impl<const N: usize> Default for PixelResults<N> {
    fn default() -> Self {
        PixelResults {
            path_m: [f64::NAN; N],
            amplitude: [0.0; N],
            offset: [0.0; N],
            crlb_m: [f64::NAN; N],
            validity: [Validity::NoSignal as u8; N],
        }
    }
}

impl<const N: usize> PixelResults<N> {
    /// Store pixel l's estimate.
    #[inline]
    pub fn set(&mut self, l: usize, e: PixelEstimate) {
        (
            self.path_m[l],
            self.amplitude[l],
            self.offset[l],
            self.crlb_m[l],
            self.validity[l],
        ) = e.stored();
    }
}

/// What a lane still needs: nothing (decided), the vector fast path, or the per-pixel
/// estimator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Lane {
    Done,
    Fast,
    Fallback,
}

/// N lanes' coarse search results, where the fine search ([`MlPlan::fine_lanes`]) starts:
/// each lane's state, the result of a lane already decided, and for the others the coarse
/// g at the best candidate and its two neighbours, that candidate's fine index (`start`,
/// and as f64 in `best`).
#[derive(Debug, Clone, Copy)]
pub(super) struct LaneStart<const N: usize> {
    pub lane: [Lane; N],
    pub early: [PixelEstimate; N],
    pub gm: [f64; N],
    pub g0: [f64; N],
    pub gp: [f64; N],
    pub best: [f64; N],
    pub start: [usize; N],
    /// The best coarse candidate.
    pub cand: [usize; N],
}

impl<const N: usize> LaneStart<N> {
    /// Every lane done (unused) until set.
    pub fn unused() -> Self {
        LaneStart {
            lane: [Lane::Done; N],
            early: [PixelEstimate::invalid(Validity::NoSignal); N],
            gm: [0.0; N],
            g0: [0.0; N],
            gp: [0.0; N],
            best: [0.0; N],
            start: [0; N],
            cand: [0; N],
        }
    }

    /// The first K lanes (K <= N).
    pub fn first<const K: usize>(&self) -> LaneStart<K> {
        LaneStart {
            lane: std::array::from_fn(|q| self.lane[q]),
            early: std::array::from_fn(|q| self.early[q]),
            gm: std::array::from_fn(|q| self.gm[q]),
            g0: std::array::from_fn(|q| self.g0[q]),
            gp: std::array::from_fn(|q| self.gp[q]),
            best: std::array::from_fn(|q| self.best[q]),
            start: std::array::from_fn(|q| self.start[q]),
            cand: std::array::from_fn(|q| self.cand[q]),
        }
    }
}

impl MlPlan {
    /// Estimate [`LANES`] pixels at once. `m` holds their samples lane-major: `m[i * LANES
    /// + l]` is sample i (the plan's delay order) of pixel l. `sigma` and the results are
    /// as for [`MlPlan::estimate`]; `scratch` holds at least [`MlPlan::scratch_len`] values.
    ///
    /// On x86-64 machines with AVX2 and FMA the lanes run in vectors; elsewhere one after
    /// the other through [`MlPlan::estimate`].
    pub fn estimate_lanes(
        &self,
        m: &[f64],
        sigma: Option<&[f64]>,
        scratch: &mut [f64],
        out: &mut LaneResults,
    ) {
        assert_eq!(m.len(), self.m * LANES, "samples of {LANES} pixels");
        assert!(
            scratch.len() >= self.lanes_scratch_len(),
            "scratch too short"
        );
        #[cfg(target_arch = "x86_64")]
        {
            if self.avx2 {
                // SAFETY: `avx2` is set only when the CPU reports AVX2 and FMA.
                unsafe {
                    // Common sizes compiled with M known (M = Mp), so the loops over the
                    // samples unroll; any other M runs the same code with M read at run time.
                    match self.m {
                        4 => self.estimate_lanes_avx2::<4>(m, sigma, scratch, out),
                        8 => self.estimate_lanes_avx2::<8>(m, sigma, scratch, out),
                        12 => self.estimate_lanes_avx2::<12>(m, sigma, scratch, out),
                        16 => self.estimate_lanes_avx2::<16>(m, sigma, scratch, out),
                        20 => self.estimate_lanes_avx2::<20>(m, sigma, scratch, out),
                        24 => self.estimate_lanes_avx2::<24>(m, sigma, scratch, out),
                        32 => self.estimate_lanes_avx2::<32>(m, sigma, scratch, out),
                        _ => self.estimate_lanes_avx2::<0>(m, sigma, scratch, out),
                    }
                };
                return;
            }
        }
        for l in 0..LANES {
            let e = self.estimate_lane(m, l, sigma.map(|s| s[l]), scratch);
            out.set(l, e);
        }
    }

    /// Lane `l` of lane-major samples through the per-pixel estimator.
    fn estimate_lane(
        &self,
        m: &[f64],
        l: usize,
        sigma: Option<f64>,
        scratch: &mut [f64],
    ) -> PixelEstimate {
        let (work, samples) = scratch.split_at_mut(LANES * self.pixel_scratch_len());
        let samples = &mut samples[..self.m];
        for (i, s) in samples.iter_mut().enumerate() {
            *s = m[i * LANES + l];
        }
        self.estimate_local(samples, sigma, work)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn estimate_lanes_avx2<const MP: usize>(
        &self,
        m: &[f64],
        sigma: Option<&[f64]>,
        scratch: &mut [f64],
        out: &mut LaneResults,
    ) {
        use std::arch::x86_64::*;
        use v::*;

        // M = Mp known at compile time (MP), or MP = 0: both taken from the plan.
        let mp = self.padded::<MP>();
        let n = if MP == 0 { self.m } else { MP };
        let ps = self.pixel_scratch_len();
        let mut lane = [Lane::Fast; LANES];
        // The results of lanes decided before the fast path's vectors are written.
        let mut early = [PixelEstimate::invalid(Validity::NoSignal); LANES];

        // Samples: non-finite lanes are flagged and zeroed; mean and centring as the
        // per-pixel estimator does them (same operations, same order).
        let mut sum = _mm256_setzero_pd();
        let mut bad = _mm256_setzero_pd();
        for i in 0..n {
            let x = _mm256_loadu_pd(m[i * LANES..].as_ptr());
            let z = _mm256_sub_pd(x, x);
            bad = _mm256_or_pd(bad, _mm256_cmp_pd::<_CMP_UNORD_Q>(z, z));
            sum = _mm256_add_pd(sum, x);
        }
        let mean = match self.offset {
            Offset::Free => _mm256_div_pd(sum, _mm256_set1_pd(n as f64)),
            Offset::Zero => _mm256_setzero_pd(),
        };
        // Centred samples, pixel-major into each lane's scratch (zero-padded to Mp), four
        // samples at a time through a 4x4 transpose; the energy per lane on the way.
        let (lanes_buf, _) = scratch.split_at_mut(LANES * ps);
        let mut energy = _mm256_setzero_pd();
        let mut i = 0;
        let (pm, pb) = (m.as_ptr(), lanes_buf.as_mut_ptr());
        while i < mp {
            let mut r = [_mm256_setzero_pd(); 4];
            for (k, rk) in r.iter_mut().enumerate().take(n - i) {
                // SAFETY: sample i + k < M of four lanes: inside `m` (asserted length).
                let x = _mm256_loadu_pd(pm.add((i + k) * LANES));
                let t = _mm256_andnot_pd(bad, _mm256_sub_pd(x, mean));
                energy = _mm256_add_pd(energy, _mm256_mul_pd(t, t));
                *rk = t;
            }
            for (l, cl) in transpose(r).iter().enumerate() {
                // SAFETY: i + 4 <= Mp: inside lane l's centred samples (Mp values at l ps)
                // and its single-precision copy (Mp values at l ps + Mp + Kp).
                _mm256_storeu_pd(pb.add(l * ps + i), *cl);
                let single = pb.add(l * ps + ps - mp / 2).cast::<f32>();
                _mm_storeu_ps(single.add(i), _mm256_cvtpd_ps(*cl));
            }
            i += 4;
        }
        let bad_bits = _mm256_movemask_pd(bad);
        let energy_a = to_array(energy);
        let norm_a = to_array(_mm256_sqrt_pd(energy));

        // Coarse search for all lanes together (each table row loaded once for the four),
        // then each lane's maximum (the first of equal values, as the per-pixel loop finds
        // it), without branches on the data.
        self.coarse_lanes::<MP>(lanes_buf);
        let kc = self.coarse_index.len();
        let (mut gm, mut g0, mut gp, mut best) =
            ([0.0; LANES], [0.0; LANES], [0.0; LANES], [0.0; LANES]);
        let (mut start, mut cand) = ([0usize; LANES], [0usize; LANES]);
        for (l, buf) in lanes_buf.chunks_exact_mut(ps).enumerate() {
            if bad_bits & (1 << l) != 0 {
                early[l] = PixelEstimate::invalid(Validity::NanInput);
                lane[l] = Lane::Done;
                continue;
            }
            if energy_a[l] == 0.0 {
                early[l] = PixelEstimate::invalid(Validity::NoSignal);
                lane[l] = Lane::Done;
                continue;
            }
            let acc = &as_f32(&mut buf[mp..mp + self.coarse_padded])[..self.coarse_padded];
            let (c, g) = first_max_f32(acc);
            if g <= 0.0 || self.surely_no_signal(g as f64, norm_a[l], sigma.map(|s| s[l])) {
                early[l] = PixelEstimate::invalid(Validity::NoSignal);
                lane[l] = Lane::Done;
                continue;
            }
            // g > 0: the maximum is a real candidate, not the zero padding.
            start[l] = self.coarse_index[c];
            cand[l] = c;
            if c > 0 && c + 2 < kc {
                // SAFETY: 0 < c and c + 1 < kc <= Kp = acc.len().
                let g = |k: usize| *acc.get_unchecked(k) as f64;
                (gm[l], g0[l], gp[l]) = (g(c - 1), g(c), g(c + 1));
                best[l] = start[l] as f64;
            } else {
                lane[l] = Lane::Fallback;
            }
        }
        let start = LaneStart {
            lane,
            early,
            gm,
            g0,
            gp,
            best,
            start,
            cand,
        };
        self.fine_lanes::<MP>(&start, mean, energy, lanes_buf, sigma, out);
    }

    /// The fine search of four lanes from their coarse maxima (`s`), on their centred
    /// samples (each lane's first Mp values of `lanes_buf`, a stride of
    /// [`MlPlan::pixel_scratch_len`] apart) with means `mean` and energies `energy` (their
    /// centred samples' sums of squares): the lanes on the fast path in
    /// vectors, the others through the per-pixel estimator's safeguarded search; every
    /// lane's result to `out` (a [`Lane::Done`] lane gets its `early` result).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn fine_lanes<const MP: usize>(
        &self,
        s: &LaneStart<LANES>,
        mean: std::arch::x86_64::__m256d,
        energy: std::arch::x86_64::__m256d,
        lanes_buf: &mut [f64],
        sigma: Option<&[f64]>,
        out: &mut LaneResults,
    ) {
        use super::FAST_STEPS;
        use std::arch::x86_64::*;
        use v::*;
        let mp = self.padded::<MP>();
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
        let fast = |l: usize| -i64::from(lane[l] == Lane::Fast);
        let mut active = _mm256_castsi256_pd(_mm256_set_epi64x(fast(3), fast(2), fast(1), fast(0)));

        if _mm256_movemask_pd(active) != 0 {
            // The parabola through the three coarse values predicts the fine cell.
            let (gm, g0, gp) = (load(&gm), load(&g0), load(&gp));
            let curv = _mm256_add_pd(_mm256_sub_pd(gm, _mm256_mul_pd(splat(2.0), g0)), gp);
            let concave = _mm256_cmp_pd::<_CMP_LT_OQ>(curv, _mm256_setzero_pd());
            let off = clamp(
                _mm256_div_pd(_mm256_mul_pd(splat(0.5), _mm256_sub_pd(gm, gp)), curv),
                -1.0,
                1.0,
            );
            let off = _mm256_and_pd(concave, self.fix_offset_lanes(&cand, off));
            let mut j = clamp(
                _mm256_floor_pd(_mm256_add_pd(
                    load(&best),
                    _mm256_mul_pd(off, splat(self.coarse as f64)),
                )),
                0.0,
                last - 1.0,
            );
            j = _mm256_and_pd(active, j);
            // Secant steps on g' in lockstep until every lane has its cell (d0 >= 0 > d1).
            let mut found = _mm256_setzero_pd();
            let mut q = [_mm256_setzero_pd(); 4];
            for _ in 0..FAST_STEPS {
                q = self.gd2_lanes::<MP>(lanes_buf, j);
                let [_, dj0, _, dj1] = q;
                let cell = _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_GE_OQ>(dj0, _mm256_setzero_pd()),
                    _mm256_cmp_pd::<_CMP_LT_OQ>(dj1, _mm256_setzero_pd()),
                );
                found = _mm256_or_pd(found, _mm256_and_pd(active, cell));
                let still = _mm256_andnot_pd(cell, active);
                let slope = _mm256_sub_pd(dj1, dj0);
                let convex = _mm256_cmp_pd::<_CMP_GE_OQ>(slope, _mm256_setzero_pd());
                let next = clamp(
                    _mm256_floor_pd(_mm256_sub_pd(j, _mm256_div_pd(dj0, slope))),
                    0.0,
                    last - 1.0,
                );
                let stuck = _mm256_cmp_pd::<_CMP_EQ_OQ>(next, j);
                active = _mm256_andnot_pd(_mm256_or_pd(convex, stuck), still);
                j = _mm256_blendv_pd(j, next, active);
                if _mm256_movemask_pd(active) == 0 {
                    break;
                }
            }
            found_bits = _mm256_movemask_pd(found) as u32;
            if found_bits != 0 {
                let lanes = (mean, energy, found);
                self.finish_lanes::<MP>(q, j, lanes, lanes_buf, sigma, out);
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

    /// The lanes the fast path did not finish: a lane that found no cell (its bit in
    /// `found` clear) and every [`Lane::Fallback`] lane take the per-pixel estimator's
    /// safeguarded search from their coarse maximum, on the samples already centred; a
    /// [`Lane::Done`] lane gets its `early` result.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn off_path_lanes<const N: usize>(
        &self,
        lane: &[Lane; N],
        found: u32,
        early: &[PixelEstimate; N],
        start: &[usize; N],
        mean: [f64; N],
        lanes_buf: &[f64],
        mp: usize,
        sigma: Option<&[f64]>,
        out: &mut PixelResults<N>,
    ) {
        let ps = self.pixel_scratch_len();
        for l in 0..N {
            match lane[l] {
                Lane::Fast if found & (1 << l) != 0 => {}
                Lane::Done => out.set(l, early[l]),
                Lane::Fast | Lane::Fallback => {
                    let mt = &lanes_buf[l * ps..l * ps + mp];
                    let e = self.bracketed::<Avx2>(mt, mean[l], start[l], sigma.map(|s| s[l]));
                    out.set(l, e);
                }
            }
        }
    }

    /// [`MlPlan::fix_offset`] per lane, for lane l's candidate `cand[l]`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(super) unsafe fn fix_offset_lanes(
        &self,
        cand: &[usize; LANES],
        x: std::arch::x86_64::__m256d,
    ) -> std::arch::x86_64::__m256d {
        use std::arch::x86_64::*;
        let [a0, a1, a2, a3] =
            v::transpose(cand.map(|c| _mm256_loadu_pd(self.start_fit[c].as_ptr())));
        let p = _mm256_add_pd(a2, _mm256_mul_pd(x, a3));
        let p = _mm256_add_pd(a1, _mm256_mul_pd(x, p));
        let p = _mm256_add_pd(a0, _mm256_mul_pd(x, p));
        v::clamp(p, -1.0, 1.0)
    }

    /// The coarse sums of every lane in single precision: lane l's sums (Kp values) into
    /// its scratch after its centred samples, from its single-precision samples (Mp values
    /// at the end of its scratch). Up to three blocks of eight candidates per pass, for all
    /// four lanes: 12 accumulators, each table vector loaded once.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn coarse_lanes<const MP: usize>(&self, lanes_buf: &mut [f64]) {
        let (mp, ps) = (self.padded::<MP>(), self.pixel_scratch_len());
        let blocks = self.coarse_padded / v::B;
        assert!(
            lanes_buf.len() >= LANES * ps && self.coarse_t32.len() == blocks * mp * v::B,
            "coarse table and scratch sizes"
        );
        // SAFETY: lane l's single-precision samples are the last Mp / 2 f64 of its scratch,
        // its sums the Kp values after its Mp centred samples (see `pixel_scratch_len`);
        // block b of the table is Mp rows of eight at b Mp 8.
        let pb = lanes_buf.as_mut_ptr();
        let mt: [*const f32; LANES] =
            std::array::from_fn(|l| pb.add(l * ps + ps - mp / 2).cast::<f32>().cast_const());
        let acc: [*mut f32; LANES] = std::array::from_fn(|l| pb.add(l * ps + mp).cast::<f32>());
        let t = self.coarse_t32.as_ptr();
        let mut b = 0;
        while b < blocks {
            let (t, acc) = (t.add(b * mp * v::B), acc.map(|a| a.add(b * v::B)));
            if blocks - b == 1 {
                v::coarse_pass::<1>(mp, mt, t, acc);
            } else {
                v::coarse_pass::<2>(mp, mt, t, acc);
            }
            b += 2;
        }
    }

    /// Mp: the compile-time `MP` when it is not 0 (then M = Mp = MP), else the plan's.
    #[inline(always)]
    pub(super) fn padded<const MP: usize>(&self) -> usize {
        if MP == 0 {
            self.mp
        } else {
            debug_assert!(MP == self.mp && MP == self.m);
            MP
        }
    }
}
