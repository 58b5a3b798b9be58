//! The LED as a first-order low-pass filter (paper eq. 7).
//!
//! The LED turns its drive x(t) into light p(t) = (x * h_LED)(t) with
//! h_LED(t) = e^(-t/tau)/tau. The drive is piecewise constant on a sample grid of step h
//! (zero-order hold), for which the filter has an exact discrete form (exponential
//! integrator):
//!
//! ```text
//! y[n] = a y[n-1] + (1 - a) x[n],  a = e^(-h/tau),
//! ```
//!
//! where `y[n]` is the light at the end of sample interval n. This is exact for every
//! tau > 0, so it neither blows up when tau << h (it returns the input) nor stalls when
//! tau >> h (the state barely moves, as it should). `1 - a` is computed as `-expm1(-h/tau)`
//! so that it keeps full relative precision when tau >> h.

/// A first-order LED low-pass with time constant `tau` seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Led {
    /// Time constant tau of h_LED, seconds (eq. 7). Must be > 0.
    pub tau: f64,
}

impl Led {
    /// An LED with time constant `tau` seconds.
    pub fn new(tau: f64) -> Self {
        Led { tau }
    }

    /// The -3 dB bandwidth 1/(2 pi tau), Hz.
    pub fn bandwidth_hz(&self) -> f64 {
        1.0 / (std::f64::consts::TAU * self.tau)
    }

    /// Filter `x` (sampled with step `h` seconds) starting from light level `y0`.
    pub fn filter(&self, x: &[f64], h: f64, y0: f64) -> Vec<f64> {
        let r = h / self.tau;
        let a = (-r).exp();
        let one_minus_a = -(-r).exp_m1();
        let mut y = y0;
        x.iter()
            .map(|&xn| {
                y = a * y + one_minus_a * xn;
                y
            })
            .collect()
    }

    /// Filter `x` as one period of a periodic drive: the result is the periodic steady
    /// state, i.e. the light of an LED that has been running the same record for ever.
    ///
    /// From a zero start the end state is y_z; the periodic start y_p satisfies
    /// y_p = a^N y_p + y_z, so y_p = y_z / (1 - a^N), with 1 - a^N = -expm1(-N h / tau).
    /// For tau far above the record this gives the record's mean, as it must.
    pub fn filter_periodic(&self, x: &[f64], h: f64) -> Vec<f64> {
        if x.is_empty() {
            return Vec::new();
        }
        let from_zero = self.filter(x, h, 0.0);
        let y_z = from_zero[from_zero.len() - 1];
        let one_minus_an = -(-(x.len() as f64) * h / self.tau).exp_m1();
        let y_p = y_z / one_minus_an;
        self.filter(x, h, y_p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The analytic step response 1 - e^(-t/tau) at the end of each sample.
    fn check_step(tau_over_h: f64) {
        let h = 1e-9;
        let led = Led::new(tau_over_h * h);
        let x = vec![1.0; 1000];
        let y = led.filter(&x, h, 0.0);
        for (n, yn) in y.iter().enumerate() {
            let t = (n + 1) as f64 * h;
            let exact = -(-t / led.tau).exp_m1();
            let tol = 1e-12 * exact.abs().max(1e-300);
            assert!(
                (yn - exact).abs() <= tol.max(1e-15),
                "tau/h={tau_over_h} n={n}: {yn} vs {exact}"
            );
            assert!(yn.is_finite());
        }
    }

    #[test]
    fn step_response_matches_analytic_for_tiny_unit_and_huge_tau() {
        check_step(1e-6);
        check_step(1.0);
        check_step(1e6);
    }

    #[test]
    fn tau_far_below_step_returns_the_input() {
        let led = Led::new(1e-18);
        let x: Vec<f64> = (0..50).map(|i| ((i * 7) % 3) as f64).collect();
        let y = led.filter(&x, 1e-9, 0.0);
        assert_eq!(x, y);
        assert_eq!(x, led.filter_periodic(&x, 1e-9));
    }

    #[test]
    fn tau_far_above_record_gives_its_mean() {
        let led = Led::new(1.0);
        let x: Vec<f64> = (0..1000)
            .map(|i| if i % 3 == 0 { 1.0 } else { 0.0 })
            .collect();
        let mean = x.iter().sum::<f64>() / x.len() as f64;
        let y = led.filter_periodic(&x, 1e-9);
        for v in y {
            assert!((v - mean).abs() < 1e-5, "{v} vs {mean}");
        }
    }

    #[test]
    fn periodic_state_is_periodic() {
        let led = Led::new(30e-9);
        let x: Vec<f64> = (0..400)
            .map(|i| if (i / 50) % 2 == 0 { 1.0 } else { 0.0 })
            .collect();
        let y = led.filter_periodic(&x, 1e-9);
        // Running the record once more from the last state gives the same light.
        let again = led.filter(&x, 1e-9, y[y.len() - 1]);
        for (a, b) in y.iter().zip(&again) {
            assert!((a - b).abs() < 1e-12);
        }
    }
}
