//! A sampled optical waveform: one period of the light a lamp emits.

/// One period of an optical power waveform on a uniform grid.
///
/// Sample `n` holds the power over `[n dt, (n+1) dt)` (zero-order hold). Waveforms
/// produced by the sources are normalised to unit mean, so that the two-tap pixel's
/// A + B is proportional to the mean power and A - B to the correlation C (see
/// [`crate::correlation`]). The record is treated as periodic: the lamp repeats it.
#[derive(Debug, Clone, PartialEq)]
pub struct Waveform {
    /// Sample step, seconds.
    pub dt: f64,
    /// Optical power per sample, arbitrary units (unit mean once normalised).
    pub samples: Vec<f64>,
}

impl Waveform {
    /// Record length N dt, seconds.
    pub fn period(&self) -> f64 {
        self.dt * self.samples.len() as f64
    }

    /// Mean of the samples.
    pub fn mean(&self) -> f64 {
        if self.samples.is_empty() {
            return 0.0;
        }
        self.samples.iter().sum::<f64>() / self.samples.len() as f64
    }

    /// Scale to unit mean. A waveform whose mean is not positive (no light) is left as it is
    /// and reported `false`.
    pub fn normalise(&mut self) -> bool {
        let m = self.mean();
        if !(m > 0.0 && m.is_finite()) {
            return false;
        }
        for s in &mut self.samples {
            *s /= m;
        }
        true
    }

    /// Time of the centre of sample `n`, seconds.
    pub fn time(&self, n: usize) -> f64 {
        (n as f64 + 0.5) * self.dt
    }
}
