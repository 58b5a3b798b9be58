//! The Cramér–Rao bound of the delay for m_i = a C(s_i - tau) + b + n_i, n_i ~ N(0, sigma^2).
//!
//! With mu_i the noiseless samples, the Fisher information of theta = (tau, a, b) is
//! J = (1/sigma^2) sum_i grad mu_i grad mu_i^T, grad mu_i = (-a C'(s_i - tau), C(s_i - tau), 1),
//! and var(tau_hat) >= [J^-1]_tautau. With b known (zero) the last row and column go.
//! Equivalently [J^-1]_tautau = sigma^2 / (a^2 |P_perp u'|^2), with u_i = C(s_i - tau),
//! u'_i = -C'(s_i - tau) and P_perp the projector onto the complement of span{u, 1}
//! (span{u} with b = 0): the form the `ml` plan tabulates.

use super::estimate::Offset;
use super::reference::ReferenceCurve;
use pptof_base::units::SPEED_OF_LIGHT;

/// Relative size of det J below which the information is singular (tau not identifiable).
const SINGULAR: f64 = 1e-12;

/// Standard deviation bound of tau, seconds; `None` if the information is singular.
pub fn crlb_tau(
    reference: &ReferenceCurve,
    delays: &[f64],
    tau: f64,
    a: f64,
    sigma: f64,
    offset: Offset,
) -> Option<f64> {
    let p = offset.unknowns();
    let mut j = [[0.0f64; 3]; 3];
    for &s in delays {
        let (c, dc) = reference.eval2(s - tau);
        let g = [-a * dc, c, 1.0];
        for r in 0..p {
            for k in 0..p {
                j[r][k] += g[r] * g[k];
            }
        }
    }
    let var = if p == 3 {
        // [J^-1]_00 = cofactor_00 / det.
        let cof = j[1][1] * j[2][2] - j[1][2] * j[2][1];
        let det = j[0][0] * cof - j[0][1] * (j[1][0] * j[2][2] - j[1][2] * j[2][0])
            + j[0][2] * (j[1][0] * j[2][1] - j[1][1] * j[2][0]);
        if det.abs() <= SINGULAR * j[0][0] * j[1][1] * j[2][2] {
            return None;
        }
        cof / det
    } else {
        let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
        if det.abs() <= SINGULAR * j[0][0] * j[1][1] {
            return None;
        }
        j[1][1] / det
    };
    let sd = sigma * var.sqrt();
    (sd.is_finite() && var > 0.0).then_some(sd)
}

/// The bound of the total path c tau, metres.
pub fn crlb_path(
    reference: &ReferenceCurve,
    delays: &[f64],
    tau: f64,
    a: f64,
    sigma: f64,
    offset: Offset,
) -> Option<f64> {
    crlb_tau(reference, delays, tau, a, sigma, offset).map(|t| t * SPEED_OF_LIGHT)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_reference_gives_the_regression_bound() {
        // C(x) = x: m_i = a (s_i - tau) + b is a straight line of slope a and intercept
        // b - a tau. With b known (0), var(tau) = sigma^2 / (a^2 sum... ) from the 2x2 case;
        // check the free case against the closed form of intercept/slope regression:
        // tau = -(intercept - b)/a, and with b free tau is not identifiable: J is singular.
        let r = ReferenceCurve::from_fn(-1.0, 1.0, 201, |x| x).unwrap();
        let s = [0.1, 0.2, 0.3, 0.4];
        assert!(crlb_tau(&r, &s, 0.05, 2.0, 0.1, Offset::Free).is_none());
        // b = 0: mu = a (s - tau); unknowns (tau, a). J = [[a^2 M, -a sum(s - tau)],
        // [-a sum(s - tau), sum (s - tau)^2]] / sigma^2.
        let (a, sigma, tau) = (2.0, 0.1, 0.05);
        let m = s.len() as f64;
        let sx: f64 = s.iter().map(|v| v - tau).sum();
        let sxx: f64 = s.iter().map(|v| (v - tau) * (v - tau)).sum();
        let var = sxx / (a * a * m * sxx - a * a * sx * sx) * sigma * sigma;
        let got = crlb_tau(&r, &s, tau, a, sigma, Offset::Zero).unwrap();
        assert!(
            (got - var.sqrt()).abs() < 1e-9 * var.sqrt(),
            "{got} vs {}",
            var.sqrt()
        );
    }

    #[test]
    fn bound_scales_with_sigma_over_a() {
        let r = ReferenceCurve::from_fn(-100e-9, 100e-9, 2001, |x| (-(x / 30e-9).powi(2)).exp())
            .unwrap();
        let s = [0.0, 12.5e-9, 25e-9, 37.5e-9];
        let base = crlb_tau(&r, &s, 20e-9, 1.0, 0.01, Offset::Free).unwrap();
        let scaled = crlb_tau(&r, &s, 20e-9, 4.0, 0.02, Offset::Free).unwrap();
        assert!((scaled / base - 0.5).abs() < 1e-12);
        // Knowing b can only help.
        assert!(crlb_tau(&r, &s, 20e-9, 1.0, 0.01, Offset::Zero).unwrap() <= base);
    }
}
