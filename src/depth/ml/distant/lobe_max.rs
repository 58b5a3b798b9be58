//! A close rival's maximum, settled in stages: g on unit templates tabulated every grid
//! spacing / [`FINE`] across the rival's two grid cells, then, where those cannot decide,
//! Newton's method on g' with the templates and their slopes evaluated from the reference
//! (a golden-section search where it does not converge).
//!
//! **Why.** The test's grid bounds a rival's maximum by its parabola plus a slack measured
//! on noiseless templates, and for delays spread across lobes that slack is large (0.040 of
//! |m~| on a 7-delay set over 13 ns at a grid of a main lobe / 8): counted at its bound,
//! every rival within it made its pixel ambiguous, and with rivals correlating 0.98 that
//! was every pixel. A rival the bound would count is therefore searched until it is known
//! to reach the test's floor or not.

use super::*;

/// Fine points per grid cell of [`Distant::fine_rows`].
const FINE: usize = 16;

/// Newton steps of [`Distant::exact_max`] before it falls back to a golden-section search.
const NEWTON_STEPS: usize = 8;

/// Newton's method has converged once its step is below this share of the bracket (two
/// fine cells): g then lies below its maximum by far less than [`REFINE_SLACK`].
const NEWTON_TOLERANCE: f64 = 1e-5;

/// Golden-section steps of [`Distant::golden_max`]: a bracket of two fine cells shrinks
/// to 0.618^20 = 7e-5 of them.
const GOLDEN_STEPS: usize = 20;

/// What the exact maximum may still lie below the lobe's, per unit |m~|: the golden
/// search's last bracket and rounding (`the_staged_search_finds_each_lobes_maximum`).
const REFINE_SLACK: f64 = 1e-6;

/// <x, y> in single precision over eight independent sums (so the loop vectorises).
#[inline]
fn dot32(x: &[f32], y: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (xc, yc) = (x.chunks_exact(8), y.chunks_exact(8));
    let tail: f32 = xc
        .remainder()
        .iter()
        .zip(yc.remainder())
        .map(|(a, b)| a * b)
        .sum();
    for (a, b) in xc.zip(yc) {
        for l in 0..8 {
            acc[l] += a[l] * b[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

impl Distant {
    /// The fine templates and their parabola's slack, once the grid is chosen.
    pub(in crate::depth::ml) fn prepare_fine(&mut self) {
        let (n, m) = (self.taus.len(), self.delays.len());
        let h = self.taus[1] - self.taus[0];
        let hf = h / FINE as f64;
        let rows = (n - 1) * FINE + 1;
        let mut fine = Vec::with_capacity(rows * m);
        for r in 0..rows {
            let t = template(
                &self.reference,
                &self.delays,
                self.offset,
                self.taus[0] + r as f64 * hf,
            );
            fine.extend(t.iter().map(|&v| v as f32));
        }
        // The slack: noiseless unit pixels at every eighth of a fine cell, against the
        // parabola through the nearest fine point and its neighbours.
        let g = |r: usize, t: &[f64]| -> f64 {
            t.iter()
                .zip(&fine[r * m..(r + 1) * m])
                .map(|(a, &b)| a * b as f64)
                .sum()
        };
        let template_at = |tau: f64| template(&self.reference, &self.delays, self.offset, tau);
        let worst = parabola_shortfall((self.taus[0], hf, rows), 8, template_at, g);
        self.fine_rows = fine;
        self.fine_slack = 2.0 * worst + 1e-5;
    }

    /// Whether the rival lobe of grid point `k` reaches `level` (g units) for the samples
    /// `m` less `mu` (|m~| = `norm`), and its maximum if it does: g on the fine templates
    /// across the point's two grid cells, climbed from the coarse vertex to its maximum,
    /// decides where it can (its best fine point is an
    /// exact sample; the parabola through it plus the fine slack bounds the maximum), else
    /// the exact search ([`Distant::exact_max`]) does.
    /// `mt` holds the same centred samples in single precision; `vertex` is where the
    /// parabola through the grid point and its neighbours peaks, in grid cells from it.
    pub(super) fn rival_reaches(
        &self,
        (m, mt): (&[f64], &[f32]),
        mu: f64,
        (k, vertex): (usize, f64),
        level: f64,
        norm: f64,
    ) -> Option<f64> {
        let mm = self.delays.len();
        let n = self.taus.len();
        debug_assert!(!self.fine_rows.is_empty(), "prepare_fine first");
        let lo = k.saturating_sub(1) * FINE;
        let hi = (k + 1).min(n - 1) * FINE;
        let last = hi - lo;
        // g at the fine points, each computed once, climbing from the coarse parabola's
        // vertex to the fine maximum (g has one maximum over the two cells).
        let mut gs = [f64::NAN; 2 * FINE + 1];
        let mut at_row = |q: usize| -> f64 {
            if gs[q].is_nan() {
                let r = lo + q;
                gs[q] = dot32(mt, &self.fine_rows[r * mm..(r + 1) * mm]) as f64;
            }
            gs[q]
        };
        let start = (k * FINE) as f64 + vertex.clamp(-1.0, 1.0) * FINE as f64;
        let mut at = ((start.round() as usize).clamp(lo, hi)) - lo;
        let mut best = at_row(at);
        loop {
            let left = if at > 0 {
                at_row(at - 1)
            } else {
                f64::NEG_INFINITY
            };
            let right = if at < last {
                at_row(at + 1)
            } else {
                f64::NEG_INFINITY
            };
            if left > best && left >= right {
                (at, best) = (at - 1, left);
            } else if right > best {
                (at, best) = (at + 1, right);
            } else {
                break;
            }
        }
        let mut peak = best;
        if at > 0 && at < last {
            let (l, r) = (gs[at - 1], gs[at + 1]);
            let curv = l - 2.0 * best + r;
            if curv < 0.0 {
                peak -= 0.125 * (r - l).powi(2) / curv;
            }
        }
        if best - 1e-5 * norm >= level {
            return Some(peak.max(best));
        }
        if peak + self.fine_slack * norm < level {
            return None;
        }
        let hf = (self.taus[1] - self.taus[0]) / FINE as f64;
        let centre = self.taus[0] + (lo + at) as f64 * hf;
        let bracket = (
            centre - if at > 0 { hf } else { 0.0 },
            centre + if at < last { hf } else { 0.0 },
        );
        let top = self.exact_max(m, mu, bracket, best - 1e-5 * norm);
        (top + REFINE_SLACK * norm >= level).then_some(top)
    }

    /// The exact maximum of g over `(a, b)` (s) for the samples `m` less `mu`: Newton's
    /// method on g' from the bracket's middle, kept inside the bracket (a step that leaves
    /// it, or a point where g is not concave, halves it instead), the templates and their
    /// first two derivatives evaluated from the reference; where that has not converged
    /// within [`NEWTON_STEPS`], a golden-section search of what is left of the bracket.
    /// Returns the best value seen (`at_least`, g at the bracket's best fine point, is
    /// one). The bracket is a fine point's two neighbouring cells, over which g has one
    /// maximum. Where the fine templates cannot settle a rival this does, so a delay set
    /// whose templates vary fast is not ruled ambiguous by a slack alone (the parabola's
    /// reached 0.04 of |m~| on a 7-delay set over 13 ns at a grid of a main lobe / 8).
    pub(super) fn exact_max(&self, m: &[f64], mu: f64, (a, b): (f64, f64), at_least: f64) -> f64 {
        let (mut lo, mut hi) = (a, b);
        let mut best = at_least;
        let mut tau = 0.5 * (lo + hi);
        let tol = NEWTON_TOLERANCE * (hi - lo);
        for _ in 0..NEWTON_STEPS {
            let (g, d1, d2) = self.g_and_slopes(m, mu, tau);
            best = best.max(g);
            if d1 > 0.0 {
                lo = tau;
            } else {
                hi = tau;
            }
            let step = if d2 < 0.0 { -d1 / d2 } else { f64::NAN };
            let next = tau + step;
            if step.abs() <= tol {
                best = best.max(self.g_and_slopes(m, mu, next.clamp(lo, hi)).0);
                return best;
            }
            tau = if next > lo && next < hi {
                next
            } else {
                0.5 * (lo + hi)
            };
        }
        best.max(self.golden_max(m, mu, (lo, hi)))
    }

    /// g(tau), g'(tau) and g''(tau) (per second) for the samples `m` less `mu`: g = N /
    /// sqrt(V) with N = <m - mu, u> and V = |u - mean u|^2 (|u|^2 with the offset zero),
    /// u_i = C(s_i - tau).
    pub(super) fn g_and_slopes(&self, m: &[f64], mu: f64, tau: f64) -> (f64, f64, f64) {
        let (mut n0, mut n1, mut n2) = (0.0, 0.0, 0.0);
        let (mut s0, mut s1, mut s2) = (0.0, 0.0, 0.0);
        let (mut q0, mut q1, mut q2) = (0.0, 0.0, 0.0);
        for (&s, &v) in self.delays.iter().zip(m) {
            let (u, c1, c2) = self.reference.eval3(s - tau);
            // d/dtau of C(s - tau) is -C'.
            let (u1, u2) = (-c1, c2);
            let x = v - mu;
            n0 += x * u;
            n1 += x * u1;
            n2 += x * u2;
            s0 += u;
            s1 += u1;
            s2 += u2;
            q0 += u * u;
            q1 += u * u1;
            q2 += u1 * u1 + u * u2;
        }
        let len = self.delays.len() as f64;
        let (v0, v1, v2) = match self.offset {
            Offset::Free => (
                q0 - s0 * s0 / len,
                2.0 * (q1 - s0 * s1 / len),
                2.0 * (q2 - (s1 * s1 + s0 * s2) / len),
            ),
            Offset::Zero => (q0, 2.0 * q1, 2.0 * q2),
        };
        if v0.is_nan() || v0 <= 0.0 {
            return (0.0, 0.0, 0.0);
        }
        let r = 1.0 / v0.sqrt();
        let r3 = r / v0;
        let g = n0 * r;
        let d1 = n1 * r - 0.5 * n0 * v1 * r3;
        let d2 = n2 * r - n1 * v1 * r3 - 0.5 * n0 * v2 * r3 + 0.75 * n0 * v1 * v1 * r3 / v0;
        (g, d1, d2)
    }

    /// The largest g seen by a golden-section search over `(a, b)` (s), its bracket shrunk
    /// [`GOLDEN_STEPS`] times.
    pub(super) fn golden_max(&self, m: &[f64], mu: f64, (a, b): (f64, f64)) -> f64 {
        let g = |tau: f64| self.g_and_slopes(m, mu, tau).0;
        let (mut lo, mut hi) = (a, b);
        let r = 0.5 * (5f64.sqrt() - 1.0);
        let (mut x1, mut x2) = (hi - r * (hi - lo), lo + r * (hi - lo));
        let (mut f1, mut f2) = (g(x1), g(x2));
        let mut best = f1.max(f2);
        for _ in 0..GOLDEN_STEPS {
            if f1 < f2 {
                lo = x1;
                (x1, f1) = (x2, f2);
                x2 = lo + r * (hi - lo);
                f2 = g(x2);
                best = best.max(f2);
            } else {
                hi = x2;
                (x2, f2) = (x1, f1);
                x1 = hi - r * (hi - lo);
                f1 = g(x1);
                best = best.max(f1);
            }
        }
        best
    }
}
