//! The reference photodiode (RPD) and the threshold circuit (paper eq. 14).
//!
//! The RPD sees the lamp directly over its own line-of-sight link ([`crate::channel`]):
//! it receives P_T eta(d) p(t), where p is the unit-mean light waveform, and its
//! transimpedance chain turns that into volts. The threshold generator's input is
//! AC-coupled (the paper thresholds "with respect to the local average"), so it sees
//!
//! y_RPD(t) = G R P_T eta (p(t) - 1)  volts  (+ optional AWGN, eq. 8)
//!
//! and outputs A = 1.8 V while y_RPD >= V_th and 0 V otherwise (eq. 14). The result is kept
//! as the list of intervals where the reference is high, with crossing times interpolated
//! between samples, so that later stages can shift it by any continuous delay.

use crate::waveform::Waveform;
use pptof_base::rng::Rng;

/// The RPD chain and the threshold circuit.
#[derive(Debug, Clone, PartialEq)]
pub struct ThresholdCircuit {
    /// Peak-to-mean conversion: volts at the threshold input per unit of (p - 1),
    /// i.e. G R P_T eta. See [`rpd_volts_per_unit`].
    pub volts_per_unit: f64,
    /// Threshold V_th, volts (the paper's circuit: -1.5..1.5 V).
    pub threshold_v: f64,
    /// High level A of the binary reference, volts (1.8 V for the PMD board).
    pub amplitude_v: f64,
    /// RMS noise on y_RPD, volts (eq. 8); 0 disables it at no cost.
    pub noise_v: f64,
    /// RMS timing jitter added to every edge of the reference, seconds; 0 disables it.
    pub jitter_s: f64,
    /// Seed for the noise and the jitter.
    pub seed: u64,
}

/// Threshold range of the paper's circuit, volts (Table I).
pub const THRESHOLD_RANGE_V: (f64, f64) = (-1.5, 1.5);
/// High level of the PMD board's external reference input, volts.
pub const REFERENCE_HIGH_V: f64 = 1.8;

/// Volts at the threshold input per unit of (p - 1): gain `g_v_per_a` (V/A) times
/// responsivity (A/W) times the received mean power P_T eta (W).
pub fn rpd_volts_per_unit(g_v_per_a: f64, responsivity_a_per_w: f64, received_w: f64) -> f64 {
    g_v_per_a * responsivity_a_per_w * received_w
}

/// The binary reference over one period: intervals `[rise, fall)` where it is high.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    /// Period of the record, seconds.
    pub period: f64,
    /// High intervals, sorted, within one period; `fall` may exceed `period` (wrap).
    pub high: Vec<(f64, f64)>,
    /// High level A, volts.
    pub amplitude_v: f64,
    /// Whether the reference is high at all times when it never toggles.
    pub constant_high: bool,
}

impl Reference {
    /// Fraction of the period during which the reference is high.
    pub fn duty(&self) -> f64 {
        if self.high.is_empty() {
            return if self.constant_high { 1.0 } else { 0.0 };
        }
        self.high.iter().map(|(a, b)| b - a).sum::<f64>() / self.period
    }

    /// True when the reference never toggles: a threshold outside the RPD's swing.
    pub fn is_constant(&self) -> bool {
        self.high.is_empty()
    }

    /// The reference value (0 or A volts) at time `t`.
    pub fn value(&self, t: f64) -> f64 {
        if self.is_constant() {
            return if self.constant_high {
                self.amplitude_v
            } else {
                0.0
            };
        }
        let t = t.rem_euclid(self.period);
        let inside = |t: f64| self.high.iter().any(|&(a, b)| t >= a && t < b);
        if inside(t) || inside(t + self.period) || inside(t - self.period) {
            self.amplitude_v
        } else {
            0.0
        }
    }
}

impl ThresholdCircuit {
    /// The RPD voltage y_RPD at each sample of `light` (without noise).
    pub fn rpd_volts(&self, light: &Waveform) -> Vec<f64> {
        light
            .samples
            .iter()
            .map(|&p| self.volts_per_unit * (p - 1.0))
            .collect()
    }

    /// Threshold `light` (unit-mean, periodic) into the binary reference of eq. 14.
    pub fn reference(&self, light: &Waveform) -> Reference {
        let mut y = self.rpd_volts(light);
        let mut rng = Rng::new(self.seed);
        crate::channel::add_awgn(&mut y, self.noise_v, &mut rng);
        let n = y.len();
        let period = light.period();
        let above: Vec<bool> = y.iter().map(|&v| v >= self.threshold_v).collect();
        // Edges: sample k-1 -> k changes state; the crossing is interpolated between the
        // sample centres t_{k-1} and t_k.
        let mut rises = Vec::new();
        let mut falls = Vec::new();
        for k in 0..n {
            let prev = (k + n - 1) % n;
            if above[k] != above[prev] {
                let (y0, y1) = (y[prev], y[k]);
                let frac = if y1 != y0 {
                    ((self.threshold_v - y0) / (y1 - y0)).clamp(0.0, 1.0)
                } else {
                    0.5
                };
                let mut t = light.time(prev) + frac * light.dt;
                if prev > k {
                    // The edge between the last and the first sample: keep times sorted.
                    t -= period;
                }
                if above[k] {
                    rises.push(t);
                } else {
                    falls.push(t);
                }
            }
        }
        if rises.is_empty() {
            return Reference {
                period,
                high: Vec::new(),
                amplitude_v: self.amplitude_v,
                constant_high: above.first().copied().unwrap_or(false),
            };
        }
        // Pair each rise with the next fall (cyclically).
        let mut high = Vec::with_capacity(rises.len());
        let first = falls.partition_point(|&f| f < rises[0]);
        for (fi, &r) in (first..).zip(&rises) {
            let f = if fi < falls.len() {
                falls[fi]
            } else {
                falls[fi - falls.len()] + period
            };
            high.push((r, f));
        }
        if self.jitter_s > 0.0 {
            let mut last = f64::NEG_INFINITY;
            for (a, b) in &mut high {
                *a += self.jitter_s * rng.normal();
                *b += self.jitter_s * rng.normal();
                // Jitter never reorders edges: a pushed-past edge meets its neighbour.
                *a = a.max(last);
                *b = b.max(*a);
                last = *b;
            }
        }
        Reference {
            period,
            high,
            amplitude_v: self.amplitude_v,
            constant_high: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(n_per_half: usize, halves: usize) -> Waveform {
        let samples = (0..n_per_half * halves)
            .map(|i| {
                if (i / n_per_half).is_multiple_of(2) {
                    2.0
                } else {
                    0.0
                }
            })
            .collect();
        Waveform { dt: 1e-9, samples }
    }

    fn circuit(th: f64) -> ThresholdCircuit {
        ThresholdCircuit {
            volts_per_unit: 1.0,
            threshold_v: th,
            amplitude_v: REFERENCE_HIGH_V,
            noise_v: 0.0,
            jitter_s: 0.0,
            seed: 0,
        }
    }

    #[test]
    fn eq_14_on_a_square_wave() {
        let light = square(10, 8);
        let r = circuit(0.0).reference(&light);
        assert_eq!(r.high.len(), 4);
        assert!((r.duty() - 0.5).abs() < 1e-12);
        // High where y = p - 1 = +1 >= 0, i.e. during the first 10 samples of each 20.
        assert_eq!(r.value(5e-9), REFERENCE_HIGH_V);
        assert_eq!(r.value(15e-9), 0.0);
        assert_eq!(r.value(25e-9), REFERENCE_HIGH_V);
    }

    #[test]
    fn crossings_are_interpolated_between_samples() {
        // A ramp from -1 to +1 crosses 0.5 three quarters of the way.
        let samples: Vec<f64> = (0..101).map(|i| i as f64 / 50.0).collect();
        let light = Waveform { dt: 1e-9, samples };
        let r = circuit(0.5).reference(&light);
        assert_eq!(r.high.len(), 1);
        let (rise, _) = r.high[0];
        // y_k = k/50 - 1 crosses 0.5 at k = 75, sample centre (75 + 0.5) ns.
        assert!((rise - 75.5e-9).abs() < 1e-15, "{rise}");
    }

    #[test]
    fn threshold_outside_the_swing_gives_a_constant_reference() {
        let light = square(10, 8);
        let low = circuit(-1.5).reference(&light);
        assert!(low.is_constant() && low.constant_high);
        assert_eq!(low.duty(), 1.0);
        let high = circuit(1.5).reference(&light);
        assert!(high.is_constant() && !high.constant_high);
        assert_eq!(high.duty(), 0.0);
    }

    #[test]
    fn jitter_moves_edges_but_keeps_them_ordered() {
        let light = square(10, 40);
        let mut c = circuit(0.0);
        c.jitter_s = 2e-9;
        let r = c.reference(&light);
        let clean = circuit(0.0).reference(&light);
        assert_eq!(r.high.len(), clean.high.len());
        assert_ne!(r.high, clean.high);
        let mut last = f64::NEG_INFINITY;
        for &(a, b) in &r.high {
            assert!(a >= last && b >= a);
            last = b;
        }
    }
}
