//! OpenVLC 1.3: Manchester-coded on-off keying through a white LED (paper eqs. 5-7).

use crate::led::Led;
use crate::waveform::Waveform;
use pptof_base::rng::Rng;

/// Parameters of the OpenVLC source. Defaults follow Table I of the paper.
#[derive(Debug, Clone, PartialEq)]
pub struct OpenVlc {
    /// Bit rate 1/T, Hz (Table I: 1 MHz modulation).
    pub bit_rate_hz: f64,
    /// Samples per bit period T; must be even so the Manchester half-bit is on the grid.
    pub samples_per_bit: usize,
    /// Bits in the periodic record.
    pub bits: usize,
    /// LED time constant tau of eq. 7, seconds.
    pub led_tau_s: f64,
    /// Seed of the pseudo-random payload.
    pub seed: u64,
}

impl Default for OpenVlc {
    fn default() -> Self {
        OpenVlc {
            bit_rate_hz: 1e6,
            samples_per_bit: 1000,
            bits: 1024,
            // A phosphor white LED behind OpenVLC's driver: about 3.2 MHz of bandwidth.
            led_tau_s: 50e-9,
            seed: 1,
        }
    }
}

/// The Manchester pulse v_j(t) of eq. 6 for bit `j` at time `t` within the bit, `t` in [0, T):
/// bit 0 is high during the first half, bit 1 during the second.
pub fn manchester_pulse(bit: bool, t: f64, period: f64) -> f64 {
    let first_half = t < 0.5 * period;
    if first_half != bit {
        1.0
    } else {
        0.0
    }
}

impl OpenVlc {
    /// The LED drive x_MC-OOK(t) of eq. 5 on the sample grid (values 0 or 1).
    pub fn drive(&self) -> Waveform {
        let period = 1.0 / self.bit_rate_hz;
        let dt = period / self.samples_per_bit as f64;
        let mut rng = Rng::new(self.seed);
        let mut samples = Vec::with_capacity(self.bits * self.samples_per_bit);
        for _ in 0..self.bits {
            let bit = rng.bit();
            for k in 0..self.samples_per_bit {
                samples.push(manchester_pulse(bit, (k as f64 + 0.5) * dt, period));
            }
        }
        Waveform { dt, samples }
    }

    /// The emitted light p_TX(t) = x_MC-OOK * h_LED (eq. 7), periodic, unit mean.
    pub fn light(&self) -> Waveform {
        let drive = self.drive();
        let led = Led::new(self.led_tau_s);
        let mut w = Waveform {
            dt: drive.dt,
            samples: led.filter_periodic(&drive.samples, drive.dt),
        };
        w.normalise();
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manchester_matches_eq_6() {
        let t = 1e-6;
        assert_eq!(manchester_pulse(false, 0.1 * t, t), 1.0);
        assert_eq!(manchester_pulse(false, 0.7 * t, t), 0.0);
        assert_eq!(manchester_pulse(true, 0.1 * t, t), 0.0);
        assert_eq!(manchester_pulse(true, 0.7 * t, t), 1.0);
    }

    #[test]
    fn drive_has_half_duty_and_one_transition_per_bit_centre() {
        let src = OpenVlc {
            bits: 64,
            samples_per_bit: 10,
            ..OpenVlc::default()
        };
        let d = src.drive();
        assert_eq!(d.samples.len(), 640);
        // Every bit is high for exactly half of its period: duty 1/2 (eq. 6).
        assert!((d.mean() - 0.5).abs() < 1e-12);
        for bit in d.samples.chunks(10) {
            assert_eq!(bit.iter().sum::<f64>(), 5.0);
            assert_ne!(bit[4], bit[5], "Manchester has a transition mid-bit");
        }
    }

    #[test]
    fn light_is_unit_mean_and_bounded() {
        let src = OpenVlc {
            bits: 64,
            ..OpenVlc::default()
        };
        let w = src.light();
        assert!((w.mean() - 1.0).abs() < 1e-12);
        // The drive is 0/1 with mean 1/2, so the normalised light lies in [0, 2].
        assert!(w.samples.iter().all(|&s| (0.0..=2.0 + 1e-12).contains(&s)));
    }
}
