//! The root-raised-cosine pulse g(t) of CAP modulation (paper eq. 11).
//!
//! With x = t/T and roll-off beta in [0, 1]:
//!
//! g(x) = [sin(pi x (1-beta)) + 4 beta x cos(pi x (1+beta))] / [pi x (1 - (4 beta x)^2)]
//!
//! normalised so that g(0) = 1 - beta + 4 beta / pi. The expression is 0/0 at x = 0 and at
//! x = +-1/(4 beta); both singularities are removable and are evaluated here by their
//! exact limits, and near them by a symmetric expansion so that no cancellation error
//! shows. For beta = 0 it is sinc(x) exactly.

use std::f64::consts::{FRAC_1_SQRT_2, PI};

/// |x| below which g is its value at 0 (error O(x^2) < 1e-16).
const ORIGIN_BAND: f64 = 1e-8;
/// Relative distance to x = 1/(4 beta) within which the limit and a central difference are used.
const EDGE_BAND: f64 = 1e-6;

/// g at x = 0: 1 - beta + 4 beta / pi.
pub fn rrc_at_zero(beta: f64) -> f64 {
    1.0 - beta + 4.0 * beta / PI
}

/// g at x = +-1/(4 beta) (beta > 0):
/// (beta / sqrt 2) [(1 + 2/pi) sin(pi/(4 beta)) + (1 - 2/pi) cos(pi/(4 beta))].
pub fn rrc_at_edge(beta: f64) -> f64 {
    let a = PI / (4.0 * beta);
    beta * FRAC_1_SQRT_2 * ((1.0 + 2.0 / PI) * a.sin() + (1.0 - 2.0 / PI) * a.cos())
}

/// The direct formula, valid away from the singular points.
fn rrc_direct(x: f64, beta: f64) -> f64 {
    let num = (PI * x * (1.0 - beta)).sin() + 4.0 * beta * x * (PI * x * (1.0 + beta)).cos();
    let den = PI * x * (1.0 - (4.0 * beta * x).powi(2));
    num / den
}

/// g(t) for time `t` and symbol period `period` (seconds), roll-off `beta` in [0, 1].
pub fn rrc(t: f64, period: f64, beta: f64) -> f64 {
    let x = t / period;
    if x.abs() < ORIGIN_BAND {
        return rrc_at_zero(beta);
    }
    if beta == 0.0 {
        return (PI * x).sin() / (PI * x);
    }
    let edge = 1.0 / (4.0 * beta);
    let dist = (x.abs() - edge) / edge;
    if dist.abs() < EDGE_BAND {
        // g is even and smooth through the edge: limit plus a central-difference slope taken
        // far enough away (4x the band) that the direct formula is accurate there.
        let h = 4.0 * EDGE_BAND * edge;
        let slope = (rrc_direct(edge + h, beta) - rrc_direct(edge - h, beta)) / (2.0 * h);
        return rrc_at_edge(beta) + slope * (x.abs() - edge);
    }
    rrc_direct(x, beta)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn origin_limit_is_exact() {
        for beta in [0.0, 0.1, 0.25, 0.5, 1.0] {
            assert_eq!(rrc(0.0, 1.0, beta), rrc_at_zero(beta));
            let near = rrc(1e-7, 1.0, beta);
            assert!(
                (near - rrc_at_zero(beta)).abs() < 1e-12,
                "beta {beta}: {near}"
            );
        }
    }

    #[test]
    fn edge_limit_is_exact_and_continuous() {
        for beta in [0.05, 0.2, 0.25, 0.5, 0.9, 1.0] {
            let edge = 1.0 / (4.0 * beta);
            let at = rrc(edge, 1.0, beta);
            assert_eq!(at, rrc_at_edge(beta));
            assert_eq!(rrc(-edge, 1.0, beta), at, "g is even");
            // Approaching from either side joins the limit smoothly.
            for rel in [1e-3, 1e-5, 1e-7, 1e-9, 1e-12] {
                for side in [-1.0, 1.0] {
                    let x = edge * (1.0 + side * rel);
                    let v = rrc(x, 1.0, beta);
                    assert!(v.is_finite());
                    // |g'| is at most a few units near the edge, so the change is below 10 rel.
                    assert!(
                        (v - at).abs() < 10.0 * rel * edge + 1e-12,
                        "beta {beta} rel {rel}: {v} vs {at}"
                    );
                }
            }
        }
    }

    #[test]
    fn beta_zero_is_sinc_and_small_beta_tends_to_it() {
        for x in [0.3, 1.0, 1.5, 2.7, -4.2] {
            let sinc = (PI * x).sin() / (PI * x);
            assert_eq!(rrc(x, 1.0, 0.0), sinc);
            assert!((rrc(x, 1.0, 1e-9) - sinc).abs() < 1e-7);
        }
    }

    #[test]
    fn known_values_and_finite_everywhere() {
        // beta = 1: g(x) = 4 x cos(2 pi x) / (pi x (1 - 16 x^2)) away from the edges.
        let x: f64 = 0.1;
        let expect = 4.0 * x * (2.0 * PI * x).cos() / (PI * x * (1.0 - 16.0 * x * x));
        assert!((rrc(x, 1.0, 1.0) - expect).abs() < 1e-14);
        // Integer symbol instants of an RRC are not zero (only the raised cosine's are),
        // but everything is finite on a fine grid through both singular points.
        for beta in [0.0, 0.125, 0.25, 0.5, 1.0] {
            for i in -4000..=4000 {
                let v = rrc(i as f64 * 1e-3, 1.0, beta);
                assert!(v.is_finite(), "beta {beta} x {}", i as f64 * 1e-3);
            }
        }
    }
}
