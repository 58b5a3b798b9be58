//! Vector helpers of the lanes; every function here needs AVX2 and FMA.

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
        let row: [__m256; NB] = std::array::from_fn(|k| _mm256_loadu_ps(t.add((k * mp + i) * B)));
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

/// One lane's dot products of its centred samples `pm` (`mp` of them, a multiple of four)
/// with the four fine rows at `pr` (c(j), c'(j), c(j + 1), c'(j + 1), each `mp` long),
/// summed four samples to a vector in sample order: the partial sums [`hsum4`] reduces.
/// Shared by the four- and eight-lane fine searches so their sums agree bit for bit.
///
/// # Safety
/// `pm` must be valid for `mp` reads and `pr` for `4 * mp`; AVX2 and FMA must be present.
#[inline(always)]
pub unsafe fn fine_row_dots(pr: *const f64, pm: *const f64, mp: usize) -> [__m256d; 4] {
    let mut a = [_mm256_setzero_pd(); 4];
    let mut i = 0;
    while i < mp {
        let x = _mm256_loadu_pd(pm.add(i));
        a[0] = _mm256_fmadd_pd(x, _mm256_loadu_pd(pr.add(i)), a[0]);
        a[1] = _mm256_fmadd_pd(x, _mm256_loadu_pd(pr.add(mp + i)), a[1]);
        a[2] = _mm256_fmadd_pd(x, _mm256_loadu_pd(pr.add(2 * mp + i)), a[2]);
        a[3] = _mm256_fmadd_pd(x, _mm256_loadu_pd(pr.add(3 * mp + i)), a[3]);
        i += 4;
    }
    a
}

/// One lane's |m~ - g c^(tau)|^2 in partial sums of four: the template Hermite-interpolated
/// from the four fine rows at `pr` with the weights `h` (h00, h10, h01, h11, splat), scaled
/// by the gain `g` (splat) and taken from the samples at `pm`. Shared by both fine searches.
///
/// # Safety
/// As [`fine_row_dots`].
#[inline(always)]
pub unsafe fn residual_row(
    pr: *const f64,
    pm: *const f64,
    [h00, h10, h01, h11]: [__m256d; 4],
    g: __m256d,
    mp: usize,
) -> __m256d {
    let mut a = _mm256_setzero_pd();
    let mut i = 0;
    while i < mp {
        let c = _mm256_mul_pd(h00, _mm256_loadu_pd(pr.add(i)));
        let c = _mm256_fmadd_pd(h10, _mm256_loadu_pd(pr.add(mp + i)), c);
        let c = _mm256_fmadd_pd(h01, _mm256_loadu_pd(pr.add(2 * mp + i)), c);
        let c = _mm256_fmadd_pd(h11, _mm256_loadu_pd(pr.add(3 * mp + i)), c);
        let r = _mm256_fnmadd_pd(g, c, _mm256_loadu_pd(pm.add(i)));
        a = _mm256_fmadd_pd(r, r, a);
        i += 4;
    }
    a
}
