//! LiFiMAX: carrierless amplitude and phase (CAP) modulation through an infrared LED
//! (paper eqs. 10-11).
//!
//! x_CAP(t) = sum_n [a_n p(t - nT) - b_n p^(t - nT)],  p = g cos(w_c t),  p^ = g sin(w_c t),
//!
//! with g the root-raised cosine of [`crate::rrc`] and (a_n, b_n) square-QAM symbols. An LED
//! cannot emit negative light, so the drive is a DC bias plus the scaled CAP signal,
//! clipped at zero, then low-passed by the LED (eq. 7).

use crate::led::Led;
use crate::rrc::rrc;
use crate::waveform::Waveform;
use pptof_base::rng::Rng;

/// Parameters of the LiFiMAX source. Defaults: a 50 MHz carrier (Table I) carrying
/// 16-QAM at 25 MBd with roll-off 0.25, through an infrared LED of about 100 MHz bandwidth.
#[derive(Debug, Clone, PartialEq)]
pub struct LiFiMax {
    /// Symbol rate 1/T, baud.
    pub symbol_rate_hz: f64,
    /// Carrier frequency w_c / 2 pi, Hz.
    pub carrier_hz: f64,
    /// RRC roll-off beta in [0, 1].
    pub rolloff: f64,
    /// QAM order: 4, 16, 64 or 256 (square constellations).
    pub qam_order: u32,
    /// Samples per symbol period T.
    pub samples_per_symbol: usize,
    /// Symbols in the periodic record.
    pub symbols: usize,
    /// Pulse span on each side of its centre, symbols.
    pub span_symbols: usize,
    /// Peak CAP excursion relative to the DC bias (modulation index); the drive is clipped at 0.
    pub modulation_index: f64,
    /// LED time constant tau of eq. 7, seconds.
    pub led_tau_s: f64,
    /// Seed of the pseudo-random symbols.
    pub seed: u64,
}

impl Default for LiFiMax {
    fn default() -> Self {
        LiFiMax {
            symbol_rate_hz: 25e6,
            carrier_hz: 50e6,
            rolloff: 0.25,
            qam_order: 16,
            samples_per_symbol: 400,
            symbols: 2048,
            span_symbols: 6,
            modulation_index: 0.8,
            led_tau_s: 1.6e-9,
            seed: 1,
        }
    }
}

impl LiFiMax {
    /// Side of the square constellation, sqrt of the QAM order.
    fn side(&self) -> u64 {
        (self.qam_order as f64).sqrt().round() as u64
    }

    /// The in-phase pulse p(t) and quadrature pulse p^(t) of eq. 11.
    pub fn pulses(&self, t: f64) -> (f64, f64) {
        let period = 1.0 / self.symbol_rate_hz;
        let g = rrc(t, period, self.rolloff);
        let w = std::f64::consts::TAU * self.carrier_hz * t;
        (g * w.cos(), g * w.sin())
    }

    /// The CAP signal x_CAP(t) of eq. 10 on the sample grid, one period of the record.
    pub fn drive(&self) -> Waveform {
        let period = 1.0 / self.symbol_rate_hz;
        let sps = self.samples_per_symbol;
        let dt = period / sps as f64;
        let n = self.symbols * sps;
        let side = self.side();
        let mut rng = Rng::new(self.seed);
        let symbols: Vec<(f64, f64)> = (0..self.symbols)
            .map(|_| {
                let level = |r: &mut Rng| 2.0 * r.below(side) as f64 - (side as f64 - 1.0);
                (level(&mut rng), level(&mut rng))
            })
            .collect();
        // The pulses are the same for every symbol: tabulate them once over +-span.
        let half = self.span_symbols * sps;
        let table: Vec<(f64, f64)> = (0..2 * half + 1)
            .map(|k| self.pulses((k as f64 - half as f64) * dt))
            .collect();
        let mut x = vec![0.0; n];
        for (i, &(a, b)) in symbols.iter().enumerate() {
            let centre = i * sps;
            for (k, &(p, q)) in table.iter().enumerate() {
                let idx = (centre + n + k - half) % n;
                x[idx] += a * p - b * q;
            }
        }
        Waveform { dt, samples: x }
    }

    /// The emitted light: bias + index * x / max|x|, clipped at 0, through the LED,
    /// periodic, unit mean.
    pub fn light(&self) -> Waveform {
        let drive = self.drive();
        let peak = drive.samples.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let scale = if peak > 0.0 {
            self.modulation_index / peak
        } else {
            0.0
        };
        let biased: Vec<f64> = drive
            .samples
            .iter()
            .map(|&v| (1.0 + scale * v).max(0.0))
            .collect();
        let led = Led::new(self.led_tau_s);
        let mut w = Waveform {
            dt: drive.dt,
            samples: led.filter_periodic(&biased, drive.dt),
        };
        w.normalise();
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pulses_follow_eq_11() {
        let src = LiFiMax::default();
        let period = 1.0 / src.symbol_rate_hz;
        for t in [0.0, 3e-9, -7.5e-9, 12e-9, period / (4.0 * src.rolloff)] {
            let (p, q) = src.pulses(t);
            let g = rrc(t, period, src.rolloff);
            let w = std::f64::consts::TAU * src.carrier_hz * t;
            assert!((p - g * w.cos()).abs() < 1e-15);
            assert!((q - g * w.sin()).abs() < 1e-15);
        }
    }

    #[test]
    fn drive_equals_a_direct_evaluation_of_eq_10() {
        let src = LiFiMax {
            symbols: 16,
            samples_per_symbol: 40,
            span_symbols: 3,
            ..LiFiMax::default()
        };
        let x = src.drive();
        let side = src.side();
        let mut rng = Rng::new(src.seed);
        let mut level = || 2.0 * rng.below(side) as f64 - (side as f64 - 1.0);
        let syms: Vec<(f64, f64)> = (0..16).map(|_| (level(), level())).collect();
        let period = 1.0 / src.symbol_rate_hz;
        let n = x.samples.len() as i64;
        for idx in [0i64, 17, 100, 333, 639] {
            let mut direct = 0.0;
            for (i, &(a, b)) in syms.iter().enumerate() {
                // Nearest periodic image of symbol i; pulses are truncated at the span.
                let mut d = (idx - i as i64 * 40).rem_euclid(n);
                if d > n / 2 {
                    d -= n;
                }
                if d.abs() <= 3 * 40 {
                    let (p, q) = src.pulses(d as f64 * period / 40.0);
                    direct += a * p - b * q;
                }
            }
            assert!(
                (x.samples[idx as usize] - direct).abs() < 1e-9,
                "sample {idx}"
            );
        }
    }

    #[test]
    fn light_is_nonnegative_unit_mean() {
        let src = LiFiMax {
            symbols: 256,
            ..LiFiMax::default()
        };
        let w = src.light();
        assert!((w.mean() - 1.0).abs() < 1e-12);
        assert!(w.samples.iter().all(|&v| v >= 0.0 && v.is_finite()));
    }
}
