//! The cubic Hermite step of the fine search written once for vectors of either width:
//! four lanes in AVX2 (`__m256d`, vector masks) and eight in AVX-512 (`__m512d`, k-masks).
//! Each function does the operations of its per-pixel twin in `super` in the same order,
//! so every width gives the same bits per lane.

#![cfg(target_arch = "x86_64")]

use std::arch::x86_64::*;

/// What the Hermite step needs of a vector of f64 lanes. Every method needs the target
/// features of its type (AVX2 and FMA, or AVX-512F), hence `unsafe`; the implementations
/// are always inlined into callers compiled with those features.
pub(super) trait Lanes: Copy {
    /// Per-lane comparison results.
    type Mask: Copy;
    unsafe fn splat(x: f64) -> Self;
    unsafe fn add(self, b: Self) -> Self;
    unsafe fn sub(self, b: Self) -> Self;
    unsafe fn mul(self, b: Self) -> Self;
    unsafe fn div(self, b: Self) -> Self;
    unsafe fn sqrt(self) -> Self;
    unsafe fn max(self, b: Self) -> Self;
    unsafe fn min(self, b: Self) -> Self;
    /// |x| (the sign bit cleared).
    unsafe fn abs(self) -> Self;
    /// -x (the sign bit flipped, so -0 for 0).
    unsafe fn negate(self) -> Self;
    /// 1 with the sign of x.
    unsafe fn sign_one(self) -> Self;
    /// Ordered comparisons (false where a lane is NaN) and "not equal or unordered".
    unsafe fn le(self, b: Self) -> Self::Mask;
    unsafe fn ge(self, b: Self) -> Self::Mask;
    unsafe fn ne_unordered(self, b: Self) -> Self::Mask;
    unsafe fn both(a: Self::Mask, b: Self::Mask) -> Self::Mask;
    /// `yes` where `m` is set, else `no`.
    unsafe fn select(m: Self::Mask, yes: Self, no: Self) -> Self;

    #[inline(always)]
    unsafe fn clamp(self, lo: f64, hi: f64) -> Self {
        self.min(Self::splat(hi)).max(Self::splat(lo))
    }
}

impl Lanes for __m256d {
    type Mask = __m256d;
    #[inline(always)]
    unsafe fn splat(x: f64) -> Self {
        _mm256_set1_pd(x)
    }
    #[inline(always)]
    unsafe fn add(self, b: Self) -> Self {
        _mm256_add_pd(self, b)
    }
    #[inline(always)]
    unsafe fn sub(self, b: Self) -> Self {
        _mm256_sub_pd(self, b)
    }
    #[inline(always)]
    unsafe fn mul(self, b: Self) -> Self {
        _mm256_mul_pd(self, b)
    }
    #[inline(always)]
    unsafe fn div(self, b: Self) -> Self {
        _mm256_div_pd(self, b)
    }
    #[inline(always)]
    unsafe fn sqrt(self) -> Self {
        _mm256_sqrt_pd(self)
    }
    #[inline(always)]
    unsafe fn max(self, b: Self) -> Self {
        _mm256_max_pd(self, b)
    }
    #[inline(always)]
    unsafe fn min(self, b: Self) -> Self {
        _mm256_min_pd(self, b)
    }
    #[inline(always)]
    unsafe fn abs(self) -> Self {
        _mm256_andnot_pd(_mm256_set1_pd(-0.0), self)
    }
    #[inline(always)]
    unsafe fn negate(self) -> Self {
        _mm256_xor_pd(self, _mm256_set1_pd(-0.0))
    }
    #[inline(always)]
    unsafe fn sign_one(self) -> Self {
        _mm256_or_pd(
            _mm256_and_pd(self, _mm256_set1_pd(-0.0)),
            _mm256_set1_pd(1.0),
        )
    }
    #[inline(always)]
    unsafe fn le(self, b: Self) -> Self::Mask {
        _mm256_cmp_pd::<_CMP_LE_OQ>(self, b)
    }
    #[inline(always)]
    unsafe fn ge(self, b: Self) -> Self::Mask {
        _mm256_cmp_pd::<_CMP_GE_OQ>(self, b)
    }
    #[inline(always)]
    unsafe fn ne_unordered(self, b: Self) -> Self::Mask {
        _mm256_cmp_pd::<_CMP_NEQ_UQ>(self, b)
    }
    #[inline(always)]
    unsafe fn both(a: Self::Mask, b: Self::Mask) -> Self::Mask {
        _mm256_and_pd(a, b)
    }
    #[inline(always)]
    unsafe fn select(m: Self::Mask, yes: Self, no: Self) -> Self {
        _mm256_blendv_pd(no, yes, m)
    }
}

impl Lanes for __m512d {
    type Mask = __mmask8;
    #[inline(always)]
    unsafe fn splat(x: f64) -> Self {
        _mm512_set1_pd(x)
    }
    #[inline(always)]
    unsafe fn add(self, b: Self) -> Self {
        _mm512_add_pd(self, b)
    }
    #[inline(always)]
    unsafe fn sub(self, b: Self) -> Self {
        _mm512_sub_pd(self, b)
    }
    #[inline(always)]
    unsafe fn mul(self, b: Self) -> Self {
        _mm512_mul_pd(self, b)
    }
    #[inline(always)]
    unsafe fn div(self, b: Self) -> Self {
        _mm512_div_pd(self, b)
    }
    #[inline(always)]
    unsafe fn sqrt(self) -> Self {
        _mm512_sqrt_pd(self)
    }
    #[inline(always)]
    unsafe fn max(self, b: Self) -> Self {
        _mm512_max_pd(self, b)
    }
    #[inline(always)]
    unsafe fn min(self, b: Self) -> Self {
        _mm512_min_pd(self, b)
    }
    #[inline(always)]
    unsafe fn abs(self) -> Self {
        _mm512_abs_pd(self)
    }
    #[inline(always)]
    unsafe fn negate(self) -> Self {
        _mm512_castsi512_pd(_mm512_xor_si512(
            _mm512_castpd_si512(self),
            _mm512_set1_epi64(i64::MIN),
        ))
    }
    #[inline(always)]
    unsafe fn sign_one(self) -> Self {
        _mm512_castsi512_pd(_mm512_or_si512(
            _mm512_and_si512(_mm512_castpd_si512(self), _mm512_set1_epi64(i64::MIN)),
            _mm512_castpd_si512(_mm512_set1_pd(1.0)),
        ))
    }
    #[inline(always)]
    unsafe fn le(self, b: Self) -> Self::Mask {
        _mm512_cmp_pd_mask::<_CMP_LE_OQ>(self, b)
    }
    #[inline(always)]
    unsafe fn ge(self, b: Self) -> Self::Mask {
        _mm512_cmp_pd_mask::<_CMP_GE_OQ>(self, b)
    }
    #[inline(always)]
    unsafe fn ne_unordered(self, b: Self) -> Self::Mask {
        _mm512_cmp_pd_mask::<_CMP_NEQ_UQ>(self, b)
    }
    #[inline(always)]
    unsafe fn both(a: Self::Mask, b: Self::Mask) -> Self::Mask {
        a & b
    }
    #[inline(always)]
    unsafe fn select(m: Self::Mask, yes: Self, no: Self) -> Self {
        _mm512_mask_blend_pd(m, no, yes)
    }
}

/// The cubic Hermite interpolant on [0, 1] per lane (as `super::hermite`).
#[inline(always)]
pub(super) unsafe fn hermite<V: Lanes>(g0: V, g1: V, d0: V, d1: V, t: V) -> V {
    let [h00, h10, h01, h11] = hermite_weights(t);
    h00.mul(g0)
        .add(h10.mul(d0))
        .add(h01.mul(g1))
        .add(h11.mul(d1))
}

/// The cubic Hermite basis at t per lane (as `super::hermite_weights`).
#[inline(always)]
pub(super) unsafe fn hermite_weights<V: Lanes>(t: V) -> [V; 4] {
    let k = |x: f64| V::splat(x);
    let t2 = t.mul(t);
    let t3 = t2.mul(t);
    [
        k(2.0).mul(t3).sub(k(3.0).mul(t2)).add(k(1.0)),
        t3.sub(k(2.0).mul(t2)).add(t),
        k(-2.0).mul(t3).add(k(3.0).mul(t2)),
        t3.sub(t2),
    ]
}

/// The fit's residual in closed form per lane (as `super::residual_closed`, the same
/// operations), from each lane's energy, g, Hermite weights and Gram entries.
#[inline(always)]
pub(super) unsafe fn residual_closed<V: Lanes>(energy: V, g: V, w: [V; 4], gram: [V; 10]) -> V {
    let [g00, g01, g02, g03, g11, g12, g13, g22, g23, g33] = gram;
    let [w0, w1, w2, w3] = w;
    let row = |a: V, b: V, c: V, d: V| a.mul(w0).add(b.mul(w1)).add(c.mul(w2)).add(d.mul(w3));
    let (gw0, gw1, gw2, gw3) = (
        row(g00, g01, g02, g03),
        row(g01, g11, g12, g13),
        row(g02, g12, g22, g23),
        row(g03, g13, g23, g33),
    );
    let q = w0
        .mul(gw0)
        .add(w1.mul(gw1))
        .add(w2.mul(gw2))
        .add(w3.mul(gw3));
    energy.sub(g.mul(g).mul(V::splat(2.0).sub(q)))
}

/// The maximising t in [0, 1] of the Hermite cubic per lane (as `super::hermite_argmax`:
/// the root choices become selections).
#[inline(always)]
pub(super) unsafe fn hermite_argmax<V: Lanes>(g0: V, g1: V, d0: V, d1: V) -> V {
    let zero = V::splat(0.0);
    let mul = |k: f64, x: V| V::splat(k).mul(x);
    let a = mul(6.0, g0)
        .add(mul(3.0, d0))
        .sub(mul(6.0, g1))
        .add(mul(3.0, d1));
    let b = mul(-6.0, g0)
        .sub(mul(4.0, d0))
        .add(mul(6.0, g1))
        .sub(mul(2.0, d1));
    let c = d0;
    let linear = a.abs().le(mul(1e-12, b.abs().add(c.abs())));
    let t_linear = V::select(b.ne_unordered(zero), c.negate().div(b), V::splat(0.5));
    let disc = b.mul(b).sub(mul(4.0, a).mul(c)).max(zero);
    let q = mul(-0.5, b.add(b.sign_one().mul(disc.sqrt())));
    let r1 = q.div(a);
    let r2 = V::select(q.ne_unordered(zero), c.div(q), r1);
    let unit = |r: V| V::both(r.ge(zero), r.le(V::splat(1.0)));
    let falling = |r: V| mul(2.0, a).mul(r).add(b).le(zero);
    let mut t = V::select(unit(r1), r1, r2);
    t = V::select(V::both(unit(r2), falling(r2)), r2, t);
    t = V::select(V::both(unit(r1), falling(r1)), r1, t);
    t = V::select(linear, t_linear, t);
    t.clamp(0.0, 1.0)
}
