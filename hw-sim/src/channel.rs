//! The line-of-sight optical channel (paper eqs. 1-4, 8, 9).
//!
//! With a transmit beam of full divergence Phi, a receiver aperture of diameter D_R at
//! distance d and system losses A_SL, eqs. 1-3 give P_R = P_T eta with
//!
//! eta = 2 D_R^2 / (Phi^2 d^2) * A_SL                                     (eq. 4)
//!
//! and the channel impulse response is h_LoS(t) = eta delta(t - d/c) (eq. 9). Eq. 4 is the
//! far-field fraction of a beam that spreads uniformly over the solid angle pi Phi^2 / 4, so
//! the irradiance it puts on a surface facing it is P_T * 8 / (pi Phi^2 d^2) * A_SL; the
//! scene uses that for the light falling on targets. The received signal adds AWGN (eq. 8).

use pptof_base::rng::Rng;
use pptof_base::units::SPEED_OF_LIGHT;

/// A line-of-sight link: beam divergence, receiver aperture and losses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LosLink {
    /// Full transmit beam divergence Phi, radians (eq. 2).
    pub divergence_rad: f64,
    /// Receiver aperture diameter D_R, metres (eq. 2).
    pub aperture_m: f64,
    /// System-dependent losses A_SL in (0, 1] (eq. 1).
    pub system_loss: f64,
}

impl LosLink {
    /// Path loss eta at distance `d` metres (eq. 4). Capped at 1: closer than the far field
    /// the aperture cannot collect more than the whole beam.
    pub fn eta(&self, d: f64) -> f64 {
        let eta = 2.0 * self.aperture_m.powi(2) / (self.divergence_rad.powi(2) * d * d)
            * self.system_loss;
        if eta.is_finite() {
            eta.min(1.0)
        } else {
            1.0
        }
    }

    /// Irradiance on a surface facing the beam at distance `d`, per watt transmitted, W/m^2/W.
    pub fn irradiance_per_watt(&self, d: f64) -> f64 {
        8.0 / (std::f64::consts::PI * self.divergence_rad.powi(2) * d * d) * self.system_loss
    }
}

/// The propagation delay Delta t = d / c of eq. 9, seconds.
pub fn propagation_delay(d: f64) -> f64 {
    d / SPEED_OF_LIGHT
}

/// Add white Gaussian noise of standard deviation `sigma` to `signal` (eq. 8).
pub fn add_awgn(signal: &mut [f64], sigma: f64, rng: &mut Rng) {
    if sigma == 0.0 {
        return;
    }
    for s in signal {
        *s += sigma * rng.normal();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eta_follows_eq_4_and_is_inverse_square() {
        let link = LosLink {
            divergence_rad: 2.0,
            aperture_m: 1e-3,
            system_loss: 0.5,
        };
        let e1 = link.eta(1.0);
        assert!((e1 - 2.0 * 1e-6 / 4.0 * 0.5).abs() < 1e-20);
        assert!((link.eta(2.0) - e1 / 4.0).abs() < 1e-20);
        // The aperture's share of the beam equals the irradiance times its area.
        let area = std::f64::consts::PI * 1e-6 / 4.0;
        assert!((link.irradiance_per_watt(3.0) * area - link.eta(3.0)).abs() < 1e-18);
        assert_eq!(link.eta(0.0), 1.0);
    }

    #[test]
    fn delay_is_distance_over_c() {
        assert!((propagation_delay(SPEED_OF_LIGHT) - 1.0).abs() < 1e-15);
        assert!((propagation_delay(0.3) - 1.000_692_3e-9).abs() < 1e-15);
    }

    #[test]
    fn awgn_has_the_requested_sigma() {
        let mut s = vec![1.0; 100_000];
        add_awgn(&mut s, 0.5, &mut Rng::new(9));
        let n = s.len() as f64;
        let mean = s.iter().sum::<f64>() / n;
        let var = s.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        assert!((mean - 1.0).abs() < 0.01);
        assert!((var.sqrt() - 0.5).abs() < 0.005);
    }
}
