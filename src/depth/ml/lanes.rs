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
        sigma: Option<f64>,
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
            let e = self.estimate_lane(m, l, sigma, scratch);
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
        self.estimate(samples, sigma, work)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn estimate_lanes_avx2<const MP: usize>(
        &self,
        m: &[f64],
        sigma: Option<f64>,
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
            if g <= 0.0 || self.surely_no_signal(g as f64, norm_a[l], sigma) {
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
        sigma: Option<f64>,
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
        sigma: Option<f64>,
        out: &mut PixelResults<N>,
    ) {
        let ps = self.pixel_scratch_len();
        for l in 0..N {
            match lane[l] {
                Lane::Fast if found & (1 << l) != 0 => {}
                Lane::Done => out.set(l, early[l]),
                Lane::Fast | Lane::Fallback => {
                    let mt = &lanes_buf[l * ps..l * ps + mp];
                    let e = self.bracketed::<Avx2>(mt, mean[l], start[l], sigma);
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

    /// g and g' (per fine step) at fine points j and j + 1 for each lane's centred samples
    /// (in `lanes_buf`, a stride of [`MlPlan::pixel_scratch_len`] apart): [g(j), g'(j),
    /// g(j + 1), g'(j + 1)], each across the lanes.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn gd2_lanes<const MP: usize>(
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
            let mut i = 0;
            while i < mp {
                let x = _mm256_loadu_pd(pm.add(i));
                a[0] = _mm256_fmadd_pd(x, _mm256_loadu_pd(pr.add(i)), a[0]);
                a[1] = _mm256_fmadd_pd(x, _mm256_loadu_pd(pr.add(mp + i)), a[1]);
                a[2] = _mm256_fmadd_pd(x, _mm256_loadu_pd(pr.add(2 * mp + i)), a[2]);
                a[3] = _mm256_fmadd_pd(x, _mm256_loadu_pd(pr.add(3 * mp + i)), a[3]);
                i += 4;
            }
        }
        let h = |q: usize| v::hsum4([acc[0][q], acc[1][q], acc[2][q], acc[3][q]]);
        [h(0), h(1), h(2), h(3)]
    }

    /// [`MlPlan::residual`] per lane: |m~ - g c^(tau)|^2 with the Hermite-interpolated
    /// template in each lane's cell (`j` its first fine point, `t` the position in it).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn residual_lanes<const MP: usize>(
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
            let [h00, h10, h01, h11] = [0, 1, 2, 3].map(|q| v::splat(w[q][l]));
            let gl = v::splat(ga[l]);
            let mut i = 0;
            while i < mp {
                let c = _mm256_mul_pd(h00, _mm256_loadu_pd(pr.add(i)));
                let c = _mm256_fmadd_pd(h10, _mm256_loadu_pd(pr.add(mp + i)), c);
                let c = _mm256_fmadd_pd(h01, _mm256_loadu_pd(pr.add(2 * mp + i)), c);
                let c = _mm256_fmadd_pd(h11, _mm256_loadu_pd(pr.add(3 * mp + i)), c);
                let r = _mm256_fnmadd_pd(gl, c, _mm256_loadu_pd(pm.add(i)));
                *a = _mm256_fmadd_pd(r, r, *a);
                i += 4;
            }
        }
        v::hsum4(acc)
    }

    /// The ten entries of [`MlPlan::gram`] at each lane's fine point, entry by entry.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(super) unsafe fn gram_lanes(&self, ja: &[usize; 4]) -> [std::arch::x86_64::__m256d; 10] {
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
    unsafe fn residual_of_fit_lanes<const MP: usize>(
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
        let ok =
            _mm256_cmp_pd::<_CMP_GE_OQ>(closed, _mm256_mul_pd(v::splat(super::CLOSED_MIN), energy));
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
    unsafe fn finish_lanes<const MP: usize>(
        &self,
        [g0, d0, g1, d1]: [std::arch::x86_64::__m256d; 4],
        j: std::arch::x86_64::__m256d,
        (mean, energy, found): (
            std::arch::x86_64::__m256d,
            std::arch::x86_64::__m256d,
            std::arch::x86_64::__m256d,
        ),
        lanes_buf: &[f64],
        sigma: Option<f64>,
        out: &mut LaneResults,
    ) {
        use hw_sim::units::SPEED_OF_LIGHT;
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
        let s = match sigma {
            Some(s) => Some(splat(s)),
            None if dof > 0 => Some(_mm256_sqrt_pd(_mm256_div_pd(
                self.residual_of_fit_lanes::<MP>(lanes_buf, (&ja, t, g), energy, found),
                splat(dof as f64),
            ))),
            None => None,
        };
        let (crlb, crlb_known) = match s {
            Some(s) => {
                no_signal = _mm256_or_pd(
                    no_signal,
                    _mm256_cmp_pd::<_CMP_LT_OQ>(g, _mm256_mul_pd(splat(self.min_snr), s)),
                );
                let crlb = _mm256_mul_pd(
                    _mm256_div_pd(s, _mm256_mul_pd(a, _mm256_sqrt_pd(info))),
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
        let outside = _mm256_or_pd(
            _mm256_cmp_pd::<_CMP_LT_OQ>(tau, splat(self.inside.0)),
            _mm256_cmp_pd::<_CMP_GT_OQ>(tau, splat(self.inside.1)),
        );
        // The frame's conventions (`LaneResults::set`): a pixel without signal has gain and
        // offset 0; path and bound are NaN unless the pixel is valid.
        let nan = splat(f64::NAN);
        let valid = _mm256_andnot_pd(_mm256_or_pd(no_signal, outside), all_lanes());
        let crlb = _mm256_blendv_pd(nan, crlb, _mm256_and_pd(valid, crlb_known));
        let path = _mm256_blendv_pd(nan, _mm256_mul_pd(tau, splat(SPEED_OF_LIGHT)), valid);
        _mm256_storeu_pd(out.path_m.as_mut_ptr(), path);
        _mm256_storeu_pd(out.amplitude.as_mut_ptr(), _mm256_andnot_pd(no_signal, a));
        _mm256_storeu_pd(out.offset.as_mut_ptr(), _mm256_andnot_pd(no_signal, b));
        _mm256_storeu_pd(out.crlb_m.as_mut_ptr(), crlb);
        let (no_signal, outside) = (_mm256_movemask_pd(no_signal), _mm256_movemask_pd(outside));
        for (l, v) in out.validity.iter_mut().enumerate() {
            *v = if no_signal & (1 << l) != 0 {
                Validity::NoSignal as u8
            } else if outside & (1 << l) != 0 {
                Validity::PeakOutsideWindow as u8
            } else {
                Validity::Valid as u8
            };
        }
    }
}

#[cfg(target_arch = "x86_64")]
/// Vector helpers; every function here needs AVX2 and FMA.
pub(super) mod v {
    use super::LANES;
    use std::arch::x86_64::*;

    #[inline(always)]
    pub unsafe fn splat(x: f64) -> __m256d {
        _mm256_set1_pd(x)
    }

    /// All lanes' mask bits set.
    #[inline(always)]
    pub unsafe fn all_lanes() -> __m256d {
        _mm256_castsi256_pd(_mm256_set1_epi64x(-1))
    }

    #[inline(always)]
    pub unsafe fn load(a: &[f64; 4]) -> __m256d {
        _mm256_loadu_pd(a.as_ptr())
    }

    #[inline(always)]
    pub unsafe fn to_array(x: __m256d) -> [f64; 4] {
        let mut a = [0.0; 4];
        _mm256_storeu_pd(a.as_mut_ptr(), x);
        a
    }

    #[inline(always)]
    pub unsafe fn clamp(x: __m256d, lo: f64, hi: f64) -> __m256d {
        _mm256_max_pd(_mm256_min_pd(x, splat(hi)), splat(lo))
    }

    /// Rows to columns of a 4x4 block.
    #[inline(always)]
    pub unsafe fn transpose(r: [__m256d; 4]) -> [__m256d; 4] {
        let t0 = _mm256_unpacklo_pd(r[0], r[1]);
        let t1 = _mm256_unpackhi_pd(r[0], r[1]);
        let t2 = _mm256_unpacklo_pd(r[2], r[3]);
        let t3 = _mm256_unpackhi_pd(r[2], r[3]);
        [
            _mm256_permute2f128_pd::<0x20>(t0, t2),
            _mm256_permute2f128_pd::<0x20>(t1, t3),
            _mm256_permute2f128_pd::<0x31>(t0, t2),
            _mm256_permute2f128_pd::<0x31>(t1, t3),
        ]
    }

    /// The horizontal sums of four vectors, one per lane: (sum s0, .., sum s3).
    #[inline(always)]
    pub unsafe fn hsum4(s: [__m256d; 4]) -> __m256d {
        let a = _mm256_hadd_pd(s[0], s[1]);
        let b = _mm256_hadd_pd(s[2], s[3]);
        _mm256_add_pd(
            _mm256_permute2f128_pd::<0x20>(a, b),
            _mm256_permute2f128_pd::<0x31>(a, b),
        )
    }

    /// A double-precision scratch region reused for single-precision values.
    #[inline(always)]
    pub fn as_f32(buf: &mut [f64]) -> &mut [f32] {
        // SAFETY: f64's alignment is a multiple of f32's, every bit pattern is a valid f32,
        // and the new slice covers exactly the bytes of `buf`, which it borrows.
        unsafe { std::slice::from_raw_parts_mut(buf.as_mut_ptr().cast::<f32>(), 2 * buf.len()) }
    }

    /// Candidates per coarse block.
    pub const B: usize = crate::depth::ml::COARSE_BLOCK;

    /// NB consecutive blocks of the coarse table from `t` (Mp rows of eight each) against
    /// the four lanes' samples `mt` (Mp each), the sums to each lane's `out`.
    #[inline(always)]
    pub unsafe fn coarse_pass<const NB: usize>(
        mp: usize,
        mt: [*const f32; LANES],
        t: *const f32,
        out: [*mut f32; LANES],
    ) {
        let mut a = [[_mm256_setzero_ps(); NB]; LANES];
        for i in 0..mp {
            let row: [__m256; NB] =
                std::array::from_fn(|k| _mm256_loadu_ps(t.add((k * mp + i) * B)));
            for (l, al) in a.iter_mut().enumerate() {
                let x = _mm256_broadcast_ss(&*mt[l].add(i));
                for (ak, rk) in al.iter_mut().zip(&row) {
                    *ak = _mm256_fmadd_ps(x, *rk, *ak);
                }
            }
        }
        for (al, o) in a.iter().zip(out) {
            for (k, ak) in al.iter().enumerate() {
                _mm256_storeu_ps(o.add(k * B), *ak);
            }
        }
    }

    /// The lanes' fine indices (exact non-negative integers held as f64).
    #[inline(always)]
    pub unsafe fn indices(j: __m256d) -> [usize; 4] {
        let mut k = [0i32; 4];
        _mm_storeu_si128(k.as_mut_ptr().cast(), _mm256_cvttpd_epi32(j));
        k.map(|x| x as usize)
    }

    /// Index and value of the first maximum of `acc` (its length a multiple of 8).
    #[inline(always)]
    pub unsafe fn first_max_f32(acc: &[f32]) -> (usize, f32) {
        let p = acc.as_ptr();
        let nv = acc.len() / 8;
        if nv <= 4 {
            // Up to 32 candidates (a window up to three main lobes wide at eight candidates
            // per lobe): four vectors, the missing ones -inf, no loops left after unrolling.
            let vs: [__m256; 4] = std::array::from_fn(|v| {
                if v < nv {
                    _mm256_loadu_ps(p.add(8 * v))
                } else {
                    _mm256_set1_ps(f32::NEG_INFINITY)
                }
            });
            let mx = _mm256_max_ps(_mm256_max_ps(vs[0], vs[1]), _mm256_max_ps(vs[2], vs[3]));
            let mx = _mm256_max_ps(mx, _mm256_permute2f128_ps::<1>(mx, mx));
            let mx = _mm256_max_ps(mx, _mm256_permute_ps::<0b0100_1110>(mx));
            let mx = _mm256_max_ps(mx, _mm256_permute_ps::<0b1011_0001>(mx));
            let bits = vs.iter().enumerate().fold(0u32, |b, (v, x)| {
                b | ((_mm256_movemask_ps(_mm256_cmp_ps::<_CMP_EQ_OQ>(*x, mx)) as u32) << (8 * v))
            });
            // The sums are finite, so the maximum is one of them: bits != 0.
            return (
                (bits.trailing_zeros() as usize).min(acc.len() - 1),
                _mm256_cvtss_f32(mx),
            );
        }
        let mut mx = _mm256_loadu_ps(p);
        for v in 1..nv {
            mx = _mm256_max_ps(mx, _mm256_loadu_ps(p.add(8 * v)));
        }
        let mx = _mm256_max_ps(mx, _mm256_permute2f128_ps::<1>(mx, mx));
        let mx = _mm256_max_ps(mx, _mm256_permute_ps::<0b0100_1110>(mx));
        let mx = _mm256_max_ps(mx, _mm256_permute_ps::<0b1011_0001>(mx));
        // Eight vectors per 64-bit mask; the first non-empty mask has the index.
        let mut base = 0;
        while base < nv {
            let mut bits = 0u64;
            for v in base..nv.min(base + 8) {
                let eq = _mm256_cmp_ps::<_CMP_EQ_OQ>(_mm256_loadu_ps(p.add(8 * v)), mx);
                bits |= (_mm256_movemask_ps(eq) as u64) << (8 * (v - base));
            }
            if bits != 0 {
                return (
                    8 * base + bits.trailing_zeros() as usize,
                    _mm256_cvtss_f32(mx),
                );
            }
            base += 8;
        }
        (0, _mm256_cvtss_f32(mx))
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::depth::ml::MlParams;
    use crate::depth::reference::ReferenceCurve;

    /// Pixels of every kind side by side: clean, noisy, low SNR, negative gain, peaks at and
    /// beyond the window's ends, dark, NaN and infinite samples.
    pub(in crate::depth::ml) fn pixel(
        kind: usize,
        delays: &[f64],
        c: &ReferenceCurve,
        rng: &mut hw_sim::rng::Rng,
    ) -> Vec<f64> {
        let u = rng.uniform();
        let (tau, a, noise) = match kind % 8 {
            0 => (-2e-9 + 12e-9 * u, 50.0 + 100.0 * rng.uniform(), 0.5),
            1 => (1e-9 + 6e-9 * u, 100.0, 1e-6),
            2 => (-2e-9 + 12e-9 * u, 2.0, 1.0),
            3 => (4e-9, -30.0, 0.5),
            4 => (-6e-9 + 3e-9 * u, 80.0, 0.5),
            5 => (11e-9 + 3e-9 * u, 80.0, 0.5),
            6 => (0.0, 0.0, 0.0),
            _ => (3e-9, 60.0, 0.5),
        };
        let mut x: Vec<f64> = delays
            .iter()
            .map(|&s| a * c.eval(s - tau) + 3.0 + noise * rng.normal())
            .collect();
        if kind % 8 == 6 {
            x.fill(7.0);
        }
        if kind % 8 == 7 {
            let i = (rng.uniform() * x.len() as f64) as usize % x.len();
            x[i] = if rng.uniform() < 0.5 {
                f64::NAN
            } else {
                f64::INFINITY
            };
        }
        x
    }

    /// The reference of the lanes' tests: a 3 ns lobe with a ripple.
    pub(in crate::depth::ml) fn reference() -> ReferenceCurve {
        ReferenceCurve::from_fn(-60e-9, 60e-9, 12001, |x| {
            (-(x / 3e-9).powi(2)).exp() * (1.0 + 0.2 * (x / 2e-9).cos())
        })
        .unwrap()
    }

    /// A plan per case (M uniform delays over a window, seconds) and offset model:
    /// (M, window, offset, delays, plan).
    pub(in crate::depth::ml) fn plans(
        c: &ReferenceCurve,
        cases: impl IntoIterator<Item = (usize, f64)>,
    ) -> Vec<(usize, f64, Offset, Vec<f64>, MlPlan)> {
        let mut out = Vec::new();
        for (m, window) in cases {
            for offset in [Offset::Free, Offset::Zero] {
                if m < offset.unknowns() {
                    continue;
                }
                let delays: Vec<f64> = (0..m).map(|i| i as f64 * window / m as f64).collect();
                let params = MlParams {
                    offset,
                    ..MlParams::default()
                };
                let plan = MlPlan::new(c, &delays, &params).unwrap();
                out.push((m, window, offset, delays, plan));
            }
        }
        out
    }

    /// Whether result l of `r` is `one` to rounding (NaN where it is NaN).
    pub(in crate::depth::ml) fn agrees<const N: usize>(
        r: &PixelResults<N>,
        l: usize,
        one: &PixelEstimate,
    ) -> bool {
        let (path, amp, off, crlb, code) = one.stored();
        let close =
            |x: f64, y: f64| (x.is_nan() && y.is_nan()) || (x - y).abs() <= 1e-9 * (1.0 + y.abs());
        r.validity[l] == code
            && close(r.path_m[l], path)
            && close(r.amplitude[l], amp)
            && close(r.offset[l], off)
            && close(r.crlb_m[l], crlb)
    }

    #[test]
    fn lanes_agree_with_the_per_pixel_estimator() {
        let c = reference();
        let mut rng = hw_sim::rng::Rng::new(5);
        let mut fast_lanes = 0;
        // A 9 ns window (24 coarse candidates) and a 40 ns one (more than 32: the general
        // path of the coarse maximum).
        let cases = [3, 4, 5, 8, 13, 16].map(|m| (m, 9e-9));
        for (m, window, offset, delays, plan) in plans(&c, cases.into_iter().chain([(16, 40e-9)])) {
            assert!(window < 10e-9 || plan.grid_sizes().0 > 32);
            let mut s1 = vec![0.0; plan.scratch_len()];
            let mut s2 = vec![0.0; plan.scratch_len()];
            let mut out = LaneResults::default();
            for round in 0..400 {
                let px: Vec<Vec<f64>> = (0..LANES)
                    .map(|l| {
                        let kind = if round % 2 == 0 { 0 } else { round * 7 + l * 3 };
                        pixel(kind, &delays, &c, &mut rng)
                    })
                    .collect();
                let mut lane_major = vec![0.0; m * LANES];
                for (l, p) in px.iter().enumerate() {
                    for i in 0..m {
                        lane_major[i * LANES + l] = p[i];
                    }
                }
                let sigma = (round % 3 == 0).then_some(0.5);
                plan.estimate_lanes(&lane_major, sigma, &mut s1, &mut out);
                for (l, p) in px.iter().enumerate() {
                    let one = plan.estimate(p, sigma, &mut s2);
                    assert!(
                        agrees(&out, l, &one),
                        "M = {m}, {offset:?}: lane {l} of {out:?} vs {one:?} from {p:?}"
                    );
                    fast_lanes += usize::from(one.validity == Validity::Valid);
                }
            }
        }
        assert!(
            fast_lanes > 4000,
            "too few valid pixels compared: {fast_lanes}"
        );
    }
}
