//! Small numerical pieces of the search: a pivoted linear solve, a mean, and the cubic
//! Hermite interpolant on one fine cell with its weights and its maximum.

#[inline(always)]
/// The solution of the N x N system a x = r by elimination with partial pivoting; None
/// when a is singular.
pub(super) fn solve<const N: usize>(mut a: [[f64; N]; N], mut r: [f64; N]) -> Option<[f64; N]> {
    for k in 0..N {
        let p = (k..N).max_by(|&i, &j| a[i][k].abs().total_cmp(&a[j][k].abs()))?;
        a.swap(k, p);
        r.swap(k, p);
        if a[k][k].abs() <= 1e-300 {
            return None;
        }
        for i in k + 1..N {
            let (f, pivot) = (a[i][k] / a[k][k], a[k]);
            for (x, p) in a[i].iter_mut().zip(pivot).skip(k) {
                *x -= f * p;
            }
            r[i] -= f * r[k];
        }
    }
    let mut x = [0.0; N];
    for k in (0..N).rev() {
        let s: f64 = (k + 1..N).map(|j| a[k][j] * x[j]).sum();
        x[k] = (r[k] - s) / a[k][k];
    }
    Some(x)
}

pub(super) fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// The cubic Hermite interpolant on [0, 1] with values g0, g1 and slopes d0, d1 (per unit t).
#[inline]
pub(super) fn hermite(g0: f64, g1: f64, d0: f64, d1: f64, t: f64) -> f64 {
    let [h00, h10, h01, h11] = hermite_weights(t);
    h00 * g0 + h10 * d0 + h01 * g1 + h11 * d1
}

/// The cubic Hermite basis at t: the weights of g0, d0, g1 and d1.
#[inline(always)]
pub(super) fn hermite_weights(t: f64) -> [f64; 4] {
    let t2 = t * t;
    let t3 = t2 * t;
    [
        2.0 * t3 - 3.0 * t2 + 1.0,
        t3 - 2.0 * t2 + t,
        -2.0 * t3 + 3.0 * t2,
        t3 - t2,
    ]
}

/// The t in [0, 1] maximising the Hermite cubic, given d0 >= 0 >= d1: the root of its
/// derivative A t^2 + B t + C where it crosses from + to -.
#[inline(always)]
pub(super) fn hermite_argmax(g0: f64, g1: f64, d0: f64, d1: f64) -> f64 {
    let a = 6.0 * g0 + 3.0 * d0 - 6.0 * g1 + 3.0 * d1;
    let b = -6.0 * g0 - 4.0 * d0 + 6.0 * g1 - 2.0 * d1;
    let c = d0;
    let t = if a.abs() <= 1e-12 * (b.abs() + c.abs()) {
        if b != 0.0 {
            -c / b
        } else {
            0.5
        }
    } else {
        let disc = (b * b - 4.0 * a * c).max(0.0);
        // Stable roots: q = -(b + sign(b) sqrt(disc)) / 2, roots q / a and c / q.
        let q = -0.5 * (b + b.signum() * disc.sqrt());
        let r1 = q / a;
        let r2 = if q != 0.0 { c / q } else { r1 };
        // The maximum is where the derivative decreases through zero: 2 a t + b < 0.
        let pick = |r: f64| (0.0..=1.0).contains(&r) && 2.0 * a * r + b <= 0.0;
        if pick(r1) {
            r1
        } else if pick(r2) {
            r2
        } else if (0.0..=1.0).contains(&r1) {
            r1
        } else {
            r2
        }
    };
    t.clamp(0.0, 1.0)
}
