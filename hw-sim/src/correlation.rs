//! The correlation a two-tap pixel measures (paper eqs. 13, 15).
//!
//! A PMD pixel driven by the binary reference q (0/1, [`crate::threshold`]) delayed by s
//! integrates the reflected light r(t) into tap A while q(t - s) is high and into tap B
//! while it is low. For one echo r(t) = Gamma p(t - tau) (eqs. 12-13):
//!
//! ```text
//! A - B = Gamma T_exp * C(s - tau),   A + B = Gamma T_exp,
//!
//! C(x) = <p(u) (2 q(u - x) - 1)> / <p>                                (eq. 15)
//! ```
//!
//! where `<.>` is the average over the (periodic) record. C is the demodulation contrast, in
//! [-1, 1]. **This is the contract the estimator relies on: a pixel whose total path
//! (emitter -> target -> camera, plus the fixed offset d_o) takes tau measures
//! m(s) = a C(s - tau) + b.** The exposure (5 ms) spans thousands of code periods, so the
//! integral over the exposure is the record average times T_exp.
//!
//! C is computed exactly for any continuous lag x: with P(t) the cumulative integral of
//! the zero-order-hold light, the time q(u - x) is high covers the intervals
//! [a_k + x, b_k + x], so C(x) = (2 sum_k [P(b_k + x) - P(a_k + x)] - P(T)) / P(T).

use crate::threshold::Reference;
use crate::waveform::Waveform;

/// The exact correlation C(x) of a light waveform with its binary reference.
#[derive(Debug, Clone)]
pub struct Correlation {
    dt: f64,
    period: f64,
    /// Cumulative integral of the light at the sample boundaries, length N + 1.
    cumulative: Vec<f64>,
    light: Vec<f64>,
    reference: Reference,
}

impl Correlation {
    /// The correlation of `light` (periodic) with `reference` (same period).
    pub fn new(light: &Waveform, reference: &Reference) -> Self {
        let mut cumulative = Vec::with_capacity(light.samples.len() + 1);
        let mut acc = 0.0;
        cumulative.push(0.0);
        for &p in &light.samples {
            acc += p * light.dt;
            cumulative.push(acc);
        }
        Correlation {
            dt: light.dt,
            period: light.period(),
            cumulative,
            light: light.samples.clone(),
            reference: reference.clone(),
        }
    }

    /// The binary reference this correlation was computed against.
    pub fn reference(&self) -> &Reference {
        &self.reference
    }

    /// Fraction of the time the reference is high (for ambient light on the taps).
    pub fn duty(&self) -> f64 {
        self.reference.duty()
    }

    /// Record period, seconds.
    pub fn period(&self) -> f64 {
        self.period
    }

    /// P(t): integral of the light from 0 to t, extended periodically.
    ///
    /// A table takes thousands of these per lag (two per interval of the reference), so
    /// the floors are casts (`f64::floor` is a library call on baseline x86-64; a cast
    /// truncates, which is the floor for the non-negative position and, corrected by one
    /// below zero, for the wraps).
    #[inline]
    fn cumulative_at(&self, t: f64) -> f64 {
        let total = self.cumulative[self.cumulative.len() - 1];
        let w = t / self.period;
        let truncated = w as i64 as f64;
        let wraps = if truncated > w {
            truncated - 1.0
        } else {
            truncated
        };
        let r = t - wraps * self.period;
        let pos = (r / self.dt).max(0.0);
        let n = self.light.len();
        let idx = (pos as usize).min(n - 1);
        let frac = pos - idx as f64;
        wraps * total + self.cumulative[idx] + frac * self.light[idx] * self.dt
    }

    /// C(x), exact for the zero-order-hold light (eq. 15).
    pub fn eval(&self, x: f64) -> f64 {
        let total = self.cumulative[self.cumulative.len() - 1];
        if self.reference.is_constant() || total <= 0.0 {
            return if self.reference.constant_high {
                1.0
            } else {
                -1.0
            };
        }
        let high: f64 = self
            .reference
            .high
            .iter()
            .map(|&(a, b)| self.cumulative_at(b + x) - self.cumulative_at(a + x))
            .sum();
        (2.0 * high - total) / total
    }

    /// Tabulate C on `x0 + i h`, i in 0..n, for fast interpolation: [`Correlation::eval`]
    /// at every lag, with the loops turned round. Lag after lag, each of the reference's
    /// intervals reads P far from the last one (a cache miss per interval, thousands per
    /// lag); interval after interval, a run of lags reads P at neighbouring samples. Each
    /// lag still sums its intervals in their order, so the values are eval's bit for bit.
    pub fn table(&self, x0: f64, h: f64, n: usize) -> CorrelationTable {
        let total = self.cumulative[self.cumulative.len() - 1];
        if self.reference.is_constant() || total <= 0.0 {
            let values = (0..n).map(|i| self.eval(x0 + i as f64 * h)).collect();
            return CorrelationTable { x0, h, values };
        }
        let run = |first: usize, out: &mut [f64]| {
            out.fill(0.0);
            for &(a, b) in &self.reference.high {
                for (j, v) in out.iter_mut().enumerate() {
                    let x = x0 + (first + j) as f64 * h;
                    *v += self.cumulative_at(b + x) - self.cumulative_at(a + x);
                }
            }
            for v in out.iter_mut() {
                *v = (2.0 * *v - total) / total;
            }
        };
        let mut values = vec![0.0; n];
        let threads = std::thread::available_parallelism()
            .map_or(1, |t| t.get())
            .min(8);
        // Runs of lags short enough that their samples stay in the cache.
        let chunk = n.div_ceil(threads).clamp(1, 4096);
        // Runs dealt out to the threads in turn.
        let mut work: Vec<Vec<(usize, &mut [f64])>> = (0..threads).map(|_| Vec::new()).collect();
        for (c, part) in values.chunks_mut(chunk).enumerate() {
            work[c % threads].push((c * chunk, part));
        }
        std::thread::scope(|s| {
            for mine in work {
                let run = &run;
                s.spawn(move || {
                    for (first, part) in mine {
                        run(first, part);
                    }
                });
            }
        });
        CorrelationTable { x0, h, values }
    }
}

/// C tabulated on a uniform lag grid, interpolated with cubic Catmull–Rom splines
/// (C^1, exact for cubics, error O(h^4) on smooth curves).
#[derive(Debug, Clone, PartialEq)]
pub struct CorrelationTable {
    /// First lag, seconds.
    pub x0: f64,
    /// Lag step, seconds.
    pub h: f64,
    /// C at each lag.
    pub values: Vec<f64>,
}

impl CorrelationTable {
    /// Lag of sample `i`, seconds.
    pub fn lag(&self, i: usize) -> f64 {
        self.x0 + i as f64 * self.h
    }

    /// Last lag of the table, seconds.
    pub fn end(&self) -> f64 {
        self.lag(self.values.len().saturating_sub(1))
    }

    /// C(x) by cubic interpolation; outside the table the end value is held.
    #[inline]
    pub fn eval(&self, x: f64) -> f64 {
        let n = self.values.len();
        // By the reciprocal, which a loop over pixels computes once.
        let pos = (x - self.x0) * (1.0 / self.h);
        if pos.is_nan() || pos <= 0.0 {
            return self.values[0];
        }
        if pos >= (n - 1) as f64 {
            return self.values[n - 1];
        }
        let i = pos as usize;
        let t = pos - i as f64;
        let v = &self.values;
        let p1 = v[i];
        let p2 = v[i + 1];
        let p0 = if i > 0 { v[i - 1] } else { 2.0 * p1 - p2 };
        let p3 = if i + 2 < n { v[i + 2] } else { 2.0 * p2 - p1 };
        let a = -0.5 * p0 + 1.5 * p1 - 1.5 * p2 + 0.5 * p3;
        let b = p0 - 2.5 * p1 + 2.0 * p2 - 0.5 * p3;
        let c = -0.5 * p0 + 0.5 * p2;
        ((a * t + b) * t + c) * t + p1
    }

    /// Full width at half maximum of the lobe around the table's largest value, seconds:
    /// the distance between the crossings of max/2 on either side, linearly interpolated.
    /// `None` if the lobe runs off either end of the table.
    pub fn main_lobe_fwhm(&self) -> Option<f64> {
        let (imax, &vmax) = self
            .values
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))?;
        let half = 0.5 * vmax;
        let left = (0..imax).rev().find(|&i| self.values[i] < half).map(|i| {
            let f = (half - self.values[i]) / (self.values[i + 1] - self.values[i]);
            self.lag(i) + f * self.h
        })?;
        let right = (imax + 1..self.values.len())
            .find(|&i| self.values[i] < half)
            .map(|i| {
                let f = (self.values[i - 1] - half) / (self.values[i - 1] - self.values[i]);
                self.lag(i - 1) + f * self.h
            })?;
        Some(right - left)
    }

    /// Lag of the table's largest value, seconds.
    pub fn peak_lag(&self) -> f64 {
        let i = self
            .values
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(i, _)| i);
        self.lag(i)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::threshold::{ThresholdCircuit, REFERENCE_HIGH_V};

    fn circuit() -> ThresholdCircuit {
        ThresholdCircuit {
            volts_per_unit: 1.0,
            threshold_v: 0.0,
            amplitude_v: REFERENCE_HIGH_V,
            noise_v: 0.0,
            jitter_s: 0.0,
            seed: 0,
        }
    }

    /// Direct evaluation of eq. 15 on a fine sub-grid: the slow, obviously-correct twin.
    fn brute(light: &Waveform, reference: &Reference, x: f64, sub: usize) -> f64 {
        let h = light.dt / sub as f64;
        let n = light.samples.len() * sub;
        let mut num = 0.0;
        let mut den = 0.0;
        for k in 0..n {
            let u = (k as f64 + 0.5) * h;
            let p = light.samples[k / sub];
            let q = reference.value(u - x) / reference.amplitude_v;
            num += p * (2.0 * q - 1.0);
            den += p;
        }
        num / den
    }

    #[test]
    fn exact_correlation_matches_brute_force() {
        let light = crate::openvlc::OpenVlc {
            bits: 32,
            samples_per_bit: 40,
            led_tau_s: 80e-9,
            ..Default::default()
        }
        .light();
        let r = circuit().reference(&light);
        let c = Correlation::new(&light, &r);
        for x in [0.0, 3.3e-9, -47.1e-9, 250e-9, -700e-9, 31.9e-6] {
            let exact = c.eval(x);
            let slow = brute(&light, &r, x, 64);
            // The brute force's own error is about one sub-sample of edge position per edge.
            assert!((exact - slow).abs() < 2e-3, "x={x}: {exact} vs {slow}");
        }
    }

    /// The table's loops turned round give eval's values bit for bit, over runs of lags
    /// split between threads and across the record's wrap (negative lags and beyond a
    /// period).
    #[test]
    fn tables_are_eval_at_every_lag() {
        let light = crate::lifimax::LiFiMax {
            symbols: 64,
            ..Default::default()
        }
        .light();
        let r = circuit().reference(&light);
        let c = Correlation::new(&light, &r);
        let (x0, h, n) = (-0.6 * c.period(), 37e-12, 9001);
        let t = c.table(x0, h, n);
        assert_eq!(t.values.len(), n);
        for (i, &v) in t.values.iter().enumerate() {
            assert_eq!(v, c.eval(x0 + i as f64 * h), "lag {i}");
        }
    }

    #[test]
    fn correlation_is_periodic_and_bounded() {
        let light = crate::openvlc::OpenVlc {
            bits: 64,
            samples_per_bit: 50,
            ..Default::default()
        }
        .light();
        let r = circuit().reference(&light);
        let c = Correlation::new(&light, &r);
        let t = c.period();
        for x in [0.0, 1e-7, 4.4e-7] {
            assert!((c.eval(x) - c.eval(x + t)).abs() < 1e-9);
            assert!((c.eval(x) - c.eval(x - 3.0 * t)).abs() < 1e-9);
            assert!(c.eval(x).abs() <= 1.0 + 1e-12);
        }
    }

    #[test]
    fn table_interpolates_smooth_curves_to_fourth_order() {
        let t = CorrelationTable {
            x0: -1.0,
            h: 0.01,
            values: (0..201)
                .map(|i| (-1.0 + i as f64 * 0.01f64).sin())
                .collect(),
        };
        for x in [-0.777, 0.0, 0.123_456, 0.9] {
            assert!((t.eval(x) - f64::sin(x)).abs() < 1e-7, "{x}");
        }
        // Catmull–Rom reproduces quadratics exactly, cubics to O(h^4) error.
        let q = |x: f64| -x * x + 2.0 * x;
        let tq = CorrelationTable {
            x0: 0.0,
            h: 0.5,
            values: (0..10).map(|i| q(i as f64 * 0.5)).collect(),
        };
        assert!((tq.eval(1.7) - q(1.7)).abs() < 1e-12);
    }
}
