//! The two inner loops of the `ml` estimator, portable and in AVX2 + FMA intrinsics: the
//! coarse search's blocked sums and the dot products of each Hermite step.

use super::COARSE_BLOCK;

/// The two inner loops of the estimator: the coarse search's K sums and the pair of dot
/// products of each Hermite step; portable, and in AVX2 + FMA intrinsics.
pub(super) trait Kernel {
    /// `acc[c]` = <mt, template c> for every candidate of the blocked table (layout: block
    /// b, sample i, lane l at ((b M + i) COARSE_BLOCK + l)).
    fn coarse(mt: &[f64], table: &[f64], acc: &mut [f64]);
    /// <a, b> and <a, c>.
    fn dot2(a: &[f64], b: &[f64], c: &[f64]) -> (f64, f64);
    /// <a, r_k> for the four consecutive rows r_k of `rows` (each as long as `a`).
    fn dot4(a: &[f64], rows: &[f64]) -> (f64, f64, f64, f64);
}

pub(super) struct Portable;

impl Kernel for Portable {
    #[inline(always)]
    fn coarse(mt: &[f64], table: &[f64], acc: &mut [f64]) {
        for (block, out) in table
            .chunks_exact(mt.len() * COARSE_BLOCK)
            .zip(acc.chunks_exact_mut(COARSE_BLOCK))
        {
            let mut r = [0.0f64; COARSE_BLOCK];
            for (&v, row) in mt.iter().zip(block.chunks_exact(COARSE_BLOCK)) {
                let row: &[f64; COARSE_BLOCK] = row.try_into().expect("a block row");
                for l in 0..COARSE_BLOCK {
                    r[l] += v * row[l];
                }
            }
            out.copy_from_slice(&r);
        }
    }

    #[inline(always)]
    fn dot2(a: &[f64], b: &[f64], c: &[f64]) -> (f64, f64) {
        dot2(a, b, c)
    }

    #[inline(always)]
    fn dot4(a: &[f64], rows: &[f64]) -> (f64, f64, f64, f64) {
        let m = a.len();
        let (g0, d0) = dot2(a, &rows[..m], &rows[m..2 * m]);
        let (g1, d1) = dot2(a, &rows[2 * m..3 * m], &rows[3 * m..4 * m]);
        (g0, d0, g1, d1)
    }
}

/// The AVX2 + FMA kernels; only reached through `estimate_avx2`, i.e. when the CPU has them.
pub(super) struct Avx2;

impl Kernel for Avx2 {
    #[inline(always)]
    fn coarse(mt: &[f64], table: &[f64], acc: &mut [f64]) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: only called on CPUs with AVX2 and FMA (see `MlPlan::estimate`).
        unsafe {
            avx2::coarse(mt, table, acc)
        }
        #[cfg(not(target_arch = "x86_64"))]
        Portable::coarse(mt, table, acc)
    }

    #[inline(always)]
    fn dot2(a: &[f64], b: &[f64], c: &[f64]) -> (f64, f64) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        unsafe {
            avx2::dot2(a, b, c)
        }
        #[cfg(not(target_arch = "x86_64"))]
        dot2(a, b, c)
    }

    #[inline(always)]
    fn dot4(a: &[f64], rows: &[f64]) -> (f64, f64, f64, f64) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        unsafe {
            avx2::dot4(a, rows)
        }
        #[cfg(not(target_arch = "x86_64"))]
        Portable::dot4(a, rows)
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::COARSE_BLOCK;
    use std::arch::x86_64::*;

    /// Horizontal sum of four lanes.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn hsum(v: __m256d) -> f64 {
        let lo = _mm256_castpd256_pd128(v);
        let hi = _mm256_extractf128_pd::<1>(v);
        let s = _mm_add_pd(lo, hi);
        _mm_cvtsd_f64(_mm_add_sd(s, _mm_unpackhi_pd(s, s)))
    }

    /// The blocked coarse sums, two blocks (four accumulators) at a time so the FMA
    /// latency is hidden.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn coarse(mt: &[f64], table: &[f64], acc: &mut [f64]) {
        let m = mt.len();
        let blocks = table.len() / (m * COARSE_BLOCK);
        assert!(acc.len() >= blocks * COARSE_BLOCK && table.len() == blocks * m * COARSE_BLOCK);
        let t = table.as_ptr();
        let out = acc.as_mut_ptr();
        let mut b = 0;
        while b + 2 <= blocks {
            let (p, q) = (
                t.add(b * m * COARSE_BLOCK),
                t.add((b + 1) * m * COARSE_BLOCK),
            );
            let (mut a0, mut a1, mut a2, mut a3) = (
                _mm256_setzero_pd(),
                _mm256_setzero_pd(),
                _mm256_setzero_pd(),
                _mm256_setzero_pd(),
            );
            for (i, &v) in mt.iter().enumerate() {
                let v = _mm256_set1_pd(v);
                let r = i * COARSE_BLOCK;
                a0 = _mm256_fmadd_pd(v, _mm256_loadu_pd(p.add(r)), a0);
                a1 = _mm256_fmadd_pd(v, _mm256_loadu_pd(p.add(r + 4)), a1);
                a2 = _mm256_fmadd_pd(v, _mm256_loadu_pd(q.add(r)), a2);
                a3 = _mm256_fmadd_pd(v, _mm256_loadu_pd(q.add(r + 4)), a3);
            }
            let o = out.add(b * COARSE_BLOCK);
            _mm256_storeu_pd(o, a0);
            _mm256_storeu_pd(o.add(4), a1);
            _mm256_storeu_pd(o.add(8), a2);
            _mm256_storeu_pd(o.add(12), a3);
            b += 2;
        }
        if b < blocks {
            let p = t.add(b * m * COARSE_BLOCK);
            let (mut a0, mut a1) = (_mm256_setzero_pd(), _mm256_setzero_pd());
            for (i, &v) in mt.iter().enumerate() {
                let v = _mm256_set1_pd(v);
                let r = i * COARSE_BLOCK;
                a0 = _mm256_fmadd_pd(v, _mm256_loadu_pd(p.add(r)), a0);
                a1 = _mm256_fmadd_pd(v, _mm256_loadu_pd(p.add(r + 4)), a1);
            }
            let o = out.add(b * COARSE_BLOCK);
            _mm256_storeu_pd(o, a0);
            _mm256_storeu_pd(o.add(4), a1);
        }
    }

    /// <a, r_k> for four consecutive rows of `rows`, in four-lane FMAs.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn dot4(a: &[f64], rows: &[f64]) -> (f64, f64, f64, f64) {
        let n = a.len();
        assert!(rows.len() == 4 * n);
        let (pa, pr) = (a.as_ptr(), rows.as_ptr());
        let (mut s0, mut s1, mut s2, mut s3) = (
            _mm256_setzero_pd(),
            _mm256_setzero_pd(),
            _mm256_setzero_pd(),
            _mm256_setzero_pd(),
        );
        let mut i = 0;
        while i + 4 <= n {
            let x = _mm256_loadu_pd(pa.add(i));
            s0 = _mm256_fmadd_pd(x, _mm256_loadu_pd(pr.add(i)), s0);
            s1 = _mm256_fmadd_pd(x, _mm256_loadu_pd(pr.add(n + i)), s1);
            s2 = _mm256_fmadd_pd(x, _mm256_loadu_pd(pr.add(2 * n + i)), s2);
            s3 = _mm256_fmadd_pd(x, _mm256_loadu_pd(pr.add(3 * n + i)), s3);
            i += 4;
        }
        let mut t = [hsum(s0), hsum(s1), hsum(s2), hsum(s3)];
        while i < n {
            for (k, tk) in t.iter_mut().enumerate() {
                *tk += a[i] * rows[k * n + i];
            }
            i += 1;
        }
        (t[0], t[1], t[2], t[3])
    }

    /// <a, b> and <a, c> in four-lane FMAs, the tail in scalars.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn dot2(a: &[f64], b: &[f64], c: &[f64]) -> (f64, f64) {
        let n = a.len();
        assert!(b.len() == n && c.len() == n);
        let (pa, pb, pc) = (a.as_ptr(), b.as_ptr(), c.as_ptr());
        let (mut sb, mut sc) = (_mm256_setzero_pd(), _mm256_setzero_pd());
        let mut i = 0;
        while i + 4 <= n {
            let x = _mm256_loadu_pd(pa.add(i));
            sb = _mm256_fmadd_pd(x, _mm256_loadu_pd(pb.add(i)), sb);
            sc = _mm256_fmadd_pd(x, _mm256_loadu_pd(pc.add(i)), sc);
            i += 4;
        }
        let (mut tb, mut tc) = (hsum(sb), hsum(sc));
        while i < n {
            tb += a[i] * b[i];
            tc += a[i] * c[i];
            i += 1;
        }
        (tb, tc)
    }
}

/// The dot products <a, b> and <a, c> together, four independent accumulators each (the
/// compiler vectorises them; a single running sum would serialise on the add latency).
#[inline(always)]
fn dot2(a: &[f64], b: &[f64], c: &[f64]) -> (f64, f64) {
    let (mut sb, mut sc) = ([0.0f64; 4], [0.0f64; 4]);
    let (ac, bc, cc) = (a.chunks_exact(4), b.chunks_exact(4), c.chunks_exact(4));
    let mut tb = 0.0;
    let mut tc = 0.0;
    for ((x, y), z) in ac
        .remainder()
        .iter()
        .zip(bc.remainder())
        .zip(cc.remainder())
    {
        tb += x * y;
        tc += x * z;
    }
    for ((x, y), z) in ac.zip(bc).zip(cc) {
        let x: &[f64; 4] = x.try_into().unwrap();
        let y: &[f64; 4] = y.try_into().unwrap();
        let z: &[f64; 4] = z.try_into().unwrap();
        for l in 0..4 {
            sb[l] += x[l] * y[l];
            sc[l] += x[l] * z[l];
        }
    }
    (
        (sb[0] + sb[1]) + (sb[2] + sb[3]) + tb,
        (sc[0] + sc[1]) + (sc[2] + sc[3]) + tc,
    )
}

/// Whether this CPU has AVX2 and FMA.
pub(super) fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether this CPU has AVX-512F besides AVX2 and FMA (for [`super::MlPlan::estimate_wide`]).
/// `PPTOF_NO_AVX512` set in the environment turns it off, to run the four-lane path.
pub(super) fn avx512_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        avx2_available()
            && std::is_x86_feature_detected!("avx512f")
            && std::env::var_os("PPTOF_NO_AVX512").is_none()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}
