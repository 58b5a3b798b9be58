//! The two-tap PMD pixel: light to electrons in taps A and B, noise, and the ADC.
//!
//! For a reference delayed by s, tap A integrates the reflected light while the reference
//! is high and tap B while it is low. With echoes (Gamma_k, tau_k) (eq. 12) carrying
//! e_k signal electrons over the exposure, and e_amb electrons of unmodulated ambient light,
//!
//! e_A = sum_k e_k (1 + C(s - tau_k)) / 2 + e_amb D,
//! e_B = sum_k e_k (1 - C(s - tau_k)) / 2 + e_amb (1 - D),
//!
//! with C the correlation of [`crate::correlation`] and D the reference's duty cycle. So
//! A - B = sum_k e_k C(s - tau_k) + e_amb (2D - 1) (eq. 15) and A + B = sum_k e_k + e_amb.
//!
//! Noise, each term optional and free when off: shot noise (Poisson, sampled exactly below
//! [`POISSON_EXACT_BELOW`] electrons and by its Gaussian limit above), read noise (Gaussian,
//! electrons RMS), and the ADC: digital numbers DN = e / (e per DN) + black level, rounded and
//! clipped to [0, 2^bits - 1]. A tap at full scale is saturated: A - B is then compressed
//! toward 0 and A + B no longer grows with the light.

use crate::scene::SensorConfig;
use pptof_base::rng::Rng;

/// Below this mean, shot noise is drawn from the Poisson law itself.
pub const POISSON_EXACT_BELOW: f64 = 30.0;

/// The sensor's conversion and noise parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Sensor {
    pub exposure_s: f64,
    pub quantum_efficiency: f64,
    pub wavelength_m: f64,
    pub electrons_per_dn: f64,
    pub black_level_dn: f64,
    pub full_scale_dn: f64,
    pub shot_noise: bool,
    pub read_noise_e: f64,
    pub quantize: bool,
}

impl Sensor {
    /// The sensor a scene describes; `wavelength` is the source's when the scene gives none.
    pub fn from_config(cfg: &SensorConfig, wavelength: f64) -> Sensor {
        Sensor {
            exposure_s: cfg.exposure_s,
            quantum_efficiency: cfg.quantum_efficiency,
            wavelength_m: cfg.wavelength_m.unwrap_or(wavelength),
            electrons_per_dn: cfg.electrons_per_dn,
            black_level_dn: cfg.black_level_dn,
            full_scale_dn: ((1u64 << cfg.adc_bits) - 1) as f64,
            shot_noise: cfg.shot_noise,
            read_noise_e: cfg.read_noise_e,
            quantize: cfg.quantize,
        }
    }

    /// A noiseless, unquantised sensor (for ground truth and for AWGN studies).
    pub fn ideal(&self) -> Sensor {
        Sensor {
            shot_noise: false,
            read_noise_e: 0.0,
            quantize: false,
            ..self.clone()
        }
    }

    /// Photo-electrons collected over the exposure from `power_w` watts on the pixel.
    pub fn electrons(&self, power_w: f64) -> f64 {
        let photon_j =
            pptof_base::units::PLANCK * pptof_base::units::SPEED_OF_LIGHT / self.wavelength_m;
        power_w * self.exposure_s * self.quantum_efficiency / photon_j
    }

    /// One tap's reading in DN (black level included) for `mean_e` expected electrons.
    ///
    /// Above [`POISSON_EXACT_BELOW`] the shot noise's Gaussian limit and the read noise are
    /// independent normals, so their sum is drawn as one normal of the summed variance
    /// (mean_e + read_noise_e^2): the same law for half the draws.
    #[inline]
    pub fn read_tap(&self, mean_e: f64, rng: &mut Rng) -> f64 {
        let read_var = if self.read_noise_e > 0.0 {
            self.read_noise_e * self.read_noise_e
        } else {
            0.0
        };
        let e = if self.shot_noise && mean_e >= POISSON_EXACT_BELOW {
            mean_e + (mean_e + read_var).sqrt() * rng.normal()
        } else {
            let shot = if self.shot_noise {
                poisson(mean_e, rng)
            } else {
                mean_e
            };
            if read_var > 0.0 {
                shot + self.read_noise_e * rng.normal()
            } else {
                shot
            }
        };
        let dn = e / self.electrons_per_dn + self.black_level_dn;
        if self.quantize {
            round_clamped(dn, self.full_scale_dn)
        } else {
            dn
        }
    }
}

/// `dn` rounded half away from zero and clipped to [0, full_scale] (NaN stays NaN). Clipped
/// first, then rounded by truncating dn + 1/2, which is the same there and, unlike
/// `f64::round`, needs no library call on baseline x86-64.
#[inline]
fn round_clamped(dn: f64, full_scale: f64) -> f64 {
    let c = dn.clamp(0.0, full_scale);
    if c.is_nan() {
        c
    } else {
        (c + 0.5) as u64 as f64
    }
}

/// A Poisson deviate of mean `lambda` < [`POISSON_EXACT_BELOW`] (Knuth's product method).
fn poisson(lambda: f64, rng: &mut Rng) -> f64 {
    if lambda <= 0.0 {
        return 0.0;
    }
    let limit = (-lambda).exp();
    let mut k = 0.0;
    let mut p = rng.uniform();
    while p > limit {
        k += 1.0;
        p *= rng.uniform();
    }
    k
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sensor() -> Sensor {
        Sensor::from_config(&SensorConfig::default(), 550e-9)
    }

    #[test]
    fn electrons_from_power_by_photon_energy() {
        let s = sensor();
        // 1 pW for 5 ms at 550 nm, QE 0.5: 1e-12 * 5e-3 * 0.5 / (h c / 550 nm).
        let photon = 6.626_070_15e-34 * 299_792_458.0 / 550e-9;
        assert!((s.electrons(1e-12) - 2.5e-15 / photon).abs() < 1e-9);
    }

    #[test]
    fn shot_noise_variance_equals_mean_in_both_regimes() {
        let s = Sensor {
            read_noise_e: 0.0,
            quantize: false,
            black_level_dn: 0.0,
            ..sensor()
        };
        let mut rng = Rng::new(4);
        for lambda in [3.0, 12.0, 500.0] {
            let n = 100_000;
            let xs: Vec<f64> = (0..n).map(|_| s.read_tap(lambda, &mut rng)).collect();
            let mean = xs.iter().sum::<f64>() / n as f64;
            let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
            assert!(
                (mean - lambda).abs() < 4.0 * (lambda / n as f64).sqrt(),
                "{lambda}: {mean}"
            );
            assert!((var / lambda - 1.0).abs() < 0.03, "{lambda}: var {var}");
        }
    }

    #[test]
    fn shot_and_read_noise_add_their_variances_in_both_regimes() {
        // Below the Poisson limit the two are drawn apart, above it as one normal: either
        // way the variance is mean + read^2 electrons^2 and the mean is unbiased.
        let read = 7.0;
        let s = Sensor {
            read_noise_e: read,
            quantize: false,
            black_level_dn: 0.0,
            electrons_per_dn: 1.0,
            ..sensor()
        };
        let mut rng = Rng::new(9);
        for lambda in [5.0, 29.0, 30.0, 800.0] {
            let n = 200_000;
            let xs: Vec<f64> = (0..n).map(|_| s.read_tap(lambda, &mut rng)).collect();
            let mean = xs.iter().sum::<f64>() / n as f64;
            let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
            let want = lambda + read * read;
            assert!(
                (mean - lambda).abs() < 4.0 * (want / n as f64).sqrt(),
                "{lambda}: mean {mean}"
            );
            // The variance's standard error is sqrt(2 / n) = 0.3 % of it.
            assert!(
                (var / want - 1.0).abs() < 0.015,
                "{lambda}: var {var}, want {want}"
            );
        }
    }

    #[test]
    fn rounding_is_half_away_from_zero_inside_the_clip() {
        for (dn, want) in [
            (0.49, 0.0),
            (0.5, 1.0),
            (2.5, 3.0),
            (3.5, 4.0),
            (-0.4, 0.0),
            (-7.0, 0.0),
            (4094.6, 4095.0),
            (5000.0, 4095.0),
        ] {
            assert_eq!(round_clamped(dn, 4095.0), want, "{dn}");
        }
        assert!(round_clamped(f64::NAN, 4095.0).is_nan());
    }

    #[test]
    fn adc_quantises_clips_and_saturates() {
        let s = Sensor {
            shot_noise: false,
            read_noise_e: 0.0,
            ..sensor()
        };
        let mut rng = Rng::new(0);
        assert_eq!(s.read_tap(10.4, &mut rng), 74.0);
        assert_eq!(s.read_tap(1e9, &mut rng), 4095.0);
        let dark = Sensor {
            black_level_dn: 0.0,
            read_noise_e: 50.0,
            ..s.clone()
        };
        for _ in 0..1000 {
            let v = dark.read_tap(0.0, &mut rng);
            assert!((0.0..=4095.0).contains(&v) && v.fract() == 0.0);
        }
    }
}
