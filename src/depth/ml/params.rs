//! The `ml` estimator's tuning: what a plan is made with.

use crate::depth::estimate::Offset;

/// Tuning of the `ml` estimator.
#[derive(Debug, Clone, PartialEq)]
pub struct MlParams {
    /// Whether b is estimated.
    pub offset: Offset,
    /// Coarse search points per main-lobe width of the reference. 8 keeps every coarse
    /// step inside the half-width of g's main peak.
    pub coarse_per_lobe: f64,
    /// Fine grid points per main-lobe width (Hermite refinement between them); the step
    /// is also at most half the reference's sample spacing, because the spline's third
    /// derivative jumps at its knots. Then the interpolation error of the delay stays far
    /// below the bound at 100 dB SNR for both sources.
    pub fine_per_lobe: f64,
    /// The probability that a pixel without signal passes detection (see
    /// [`crate::depth::detection`]): the threshold on g is set from it, for the noise known
    /// and for the noise estimated from the residual.
    pub false_alarm: f64,
    /// The fit test with sigma known: the probability that a pixel with one echo is
    /// flagged [`Validity::Mixed`](crate::depth::Validity::Mixed) because its residual exceeds the chi^2 quantile of
    /// 1 - this (M - 3 degrees of freedom, M - 2 with the offset fixed). None: no test.
    pub fit_false_alarm: Option<f64>,
    /// Upper bound on the fine grid size (memory: 2 M f64 per point).
    pub max_fine_points: usize,
    /// The distant-hypothesis test (module `distant`): the rate at which a surface at
    /// another lobe's delay (beyond the window, or a secondary peak inside it) passes as
    /// valid. None (the default here: the bare estimator of one lobe, whose tests compare
    /// it with the bound): no test. The daemon and `pptof depth` run it at 1e-6 unless
    /// told otherwise (`[depth] ambiguity`, `--ambiguity`).
    pub distant_false_alarm: Option<f64>,
    /// The delays tau (seconds, total path / c) the scene can produce, which the test
    /// considers; None: every positive delay the reference covers (a path is never
    /// negative).
    pub distant_range_s: Option<(f64, f64)>,
    /// The reported bound's gain (**The bound near detection**, docs/depth.md): the CRLB
    /// is evaluated at a^ (1 - k sigma / g), the gain's lower confidence bound k noise
    /// standard deviations of g below its estimate, instead of at a^. Near detection
    /// the pixels that pass are those whose noise raised g, so a^ is too large and the
    /// CRLB at a^ too small (on a room at the edge of detection a^ was 14 % above the
    /// truth on average); far above it the factor g / (g - k sigma) goes to 1. 0 (the
    /// default here, whose tests compare the bare estimator with the CRLB): the CRLB at
    /// a^. The daemon and `pptof depth` use [`GAIN_MARGIN`].
    pub gain_margin: f64,
    /// The multipath bound (module `multipath`): the rate at which a pixel's returns
    /// spread beyond the bound it is given. None (the default, and the daemon's): no
    /// bound, the one-echo estimate as it is.
    pub multipath_rate: Option<f64>,
}

/// The gain margin k the daemon and `pptof depth` use: a one-sided 84 % lower bound of
/// the gain, g - sigma. On a room at the edge of detection it restores the bound (the
/// errors' RMS 1.09 bounds at a^, 0.96 at a^ (1 - sigma / g); a^ was 14 % high there);
/// two sigma over-covers (RMS 0.86 on pixels just above detection).
pub const GAIN_MARGIN: f64 = 1.0;

impl Default for MlParams {
    fn default() -> Self {
        MlParams {
            offset: Offset::Free,
            coarse_per_lobe: 8.0,
            fine_per_lobe: 256.0,
            false_alarm: 1e-6,
            fit_false_alarm: None,
            max_fine_points: 1 << 18,
            distant_false_alarm: None,
            distant_range_s: None,
            gain_margin: 0.0,
            multipath_rate: None,
        }
    }
}
