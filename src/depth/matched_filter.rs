//! The paper's matched filter, exactly as eqs. 16-19: kept to reproduce the paper.
//!
//! The reference Y_GT is used on its own sample grid (lag step Delta). For each candidate
//! delay tau_u = u Delta (u an integer), the test vector of eq. 17 takes, for each swept
//! delay s_i, the reference sample at lag s_i - tau_u; off the grid the nearest sample is
//! taken, which is the paper's off-grid mismatch (section IV-B.3). The estimate is the
//! candidate maximising the raw inner product <Y_Meas, Y_Test(tau_u)> (eq. 18), and the
//! path is c tau (eq. 19 halves it for a monostatic camera; here the geometry does that).
//! No gain, offset or normalisation enters the argmax: that is the paper's estimator, and
//! the source of its bias where |Y_Test| varies with the candidate (the `ml` estimator
//! removes it). Gain and offset are fitted afterwards at the chosen delay, for reporting.

use super::crlb::crlb_path;
use super::estimate::{Offset, PixelEstimate, Validity};
use super::ml::{PlanError, SearchRange};
use super::reference::ReferenceCurve;
use pptof_base::units::SPEED_OF_LIGHT;

/// Precomputed test vectors of eq. 17 for one delay set.
///
/// ```
/// use pptof::depth::matched_filter::PaperPlan;
/// use pptof::depth::reference::ReferenceCurve;
/// use pptof::depth::Offset;
///
/// // The paper's setting: a Gaussian pulse (sigma 44.8 ns) on a 1 ns grid, delays spanning
/// // the pulse, the true delay on the grid.
/// let c = ReferenceCurve::from_fn(-800e-9, 800e-9, 1601, |x| (-0.5 * (x / 44.8e-9).powi(2)).exp()).unwrap();
/// let delays: Vec<f64> = (0..16).map(|i| i as f64 * 24e-9).collect();
/// let plan = PaperPlan::new(&c, &delays, Offset::Free).unwrap();
/// let m: Vec<f64> = delays.iter().map(|&s| c.eval(s - 180e-9)).collect();
/// let est = plan.estimate(&m, None);
/// assert!((est.path_m / 299_792_458.0 - 180e-9).abs() < 1e-18);
/// ```
#[derive(Debug, Clone)]
pub struct PaperPlan {
    m: usize,
    delays: Vec<f64>,
    reference: ReferenceCurve,
    offset: Offset,
    /// Candidate delays, seconds, and their test vectors (row-major, M each).
    taus: Vec<f64>,
    tests: Vec<f64>,
    inside: (f64, f64),
    /// As in the `ml` plan: beyond this bound the delay is not determined.
    uninformative_m: f64,
    /// The reference's main-lobe width, seconds.
    lobe: f64,
}

impl PaperPlan {
    /// Test vectors for `delays` against `reference`, which must be uniformly sampled.
    pub fn new(
        reference: &ReferenceCurve,
        delays: &[f64],
        offset: Offset,
    ) -> Result<PaperPlan, PlanError> {
        let m = delays.len();
        if m < 2 {
            return Err(PlanError::TooFewDelays(m, 2));
        }
        if let Some(&d) = delays.iter().find(|d| !d.is_finite()) {
            return Err(PlanError::BadDelay(d));
        }
        let lags = reference.lags();
        let step = (lags[lags.len() - 1] - lags[0]) / (lags.len() - 1) as f64;
        let SearchRange {
            inside,
            range: (a, b),
            smin,
            smax,
        } = SearchRange::new(reference, delays)?;
        let lobe = reference.main_lobe_width();
        let (u0, u1) = ((a / step).ceil() as i64, (b / step).floor() as i64);
        if u1 < u0 {
            let (lo, hi) = reference.domain();
            return Err(PlanError::ReferenceTooShort { lo, hi, smin, smax });
        }
        let taus: Vec<f64> = (u0..=u1).map(|u| u as f64 * step).collect();
        let values = reference.values();
        let mut tests = Vec::with_capacity(taus.len() * m);
        for &tau in &taus {
            for &s in delays {
                let k = ((s - tau - lags[0]) / step)
                    .round()
                    .clamp(0.0, (lags.len() - 1) as f64) as usize;
                tests.push(values[k]);
            }
        }
        Ok(PaperPlan {
            m,
            delays: delays.to_vec(),
            reference: reference.clone(),
            offset,
            taus,
            tests,
            inside,
            uninformative_m: (smax - smin) * SPEED_OF_LIGHT / 12f64.sqrt(),
            lobe,
        })
    }

    /// Number of delays M.
    pub fn delays(&self) -> usize {
        self.m
    }

    /// The candidate delays (the reference's grid within the search range), seconds.
    pub fn candidates(&self) -> &[f64] {
        &self.taus
    }

    /// Estimate one pixel (eq. 18). `sigma` as for [`crate::depth::ml::MlPlan::estimate`].
    pub fn estimate(&self, m: &[f64], sigma: Option<f64>) -> PixelEstimate {
        if m.iter().any(|v| !v.is_finite()) {
            return PixelEstimate::invalid(Validity::NanInput);
        }
        let energy: f64 = m.iter().map(|v| v * v).sum();
        if energy == 0.0 {
            return PixelEstimate::invalid(Validity::NoSignal);
        }
        let (mut best, mut best_v) = (0, f64::NEG_INFINITY);
        for (u, t) in self.tests.chunks_exact(self.m).enumerate() {
            let v: f64 = m.iter().zip(t).map(|(a, b)| a * b).sum();
            if v > best_v {
                best_v = v;
                best = u;
            }
        }
        let tau = self.taus[best];
        // Gain and offset by least squares at the chosen delay, for reporting.
        let t = &self.tests[best * self.m..(best + 1) * self.m];
        let n = self.m as f64;
        let (a, b) = match self.offset {
            Offset::Free => {
                let (mt, mm) = (t.iter().sum::<f64>() / n, m.iter().sum::<f64>() / n);
                let sxy: f64 = t.iter().zip(m).map(|(x, y)| (x - mt) * (y - mm)).sum();
                let sxx: f64 = t.iter().map(|x| (x - mt).powi(2)).sum();
                let a = if sxx > 0.0 { sxy / sxx } else { 0.0 };
                (a, mm - a * mt)
            }
            Offset::Zero => {
                let sxx: f64 = t.iter().map(|x| x * x).sum();
                (if sxx > 0.0 { best_v / sxx } else { 0.0 }, 0.0)
            }
        };
        if !(best_v > 0.0 && a > 0.0) {
            return PixelEstimate::invalid(Validity::NoSignal);
        }
        let residual: f64 = t.iter().zip(m).map(|(x, y)| (y - a * x - b).powi(2)).sum();
        let dof = self.m.saturating_sub(self.offset.unknowns());
        let sigma = sigma.or_else(|| (dof > 0).then(|| (residual / dof as f64).sqrt()));
        // Within half a lobe of the window's ends the pulse is truncated by the delays, the
        // norm of the test vectors changes fastest, and the raw inner product's bias is at
        // its worst: such peaks are reported as outside the window.
        let at_edge = best == 0 || best == self.taus.len() - 1;
        let margin = 0.5 * self.lobe;
        let validity = if at_edge || tau < self.inside.0 + margin || tau > self.inside.1 - margin {
            Validity::PeakOutsideWindow
        } else {
            Validity::Valid
        };
        let crlb =
            sigma.and_then(|s| crlb_path(&self.reference, &self.delays, tau, a, s, self.offset));
        if crlb.is_some_and(|c| c > self.uninformative_m) {
            return PixelEstimate::invalid(Validity::NoSignal);
        }
        PixelEstimate {
            path_m: tau * SPEED_OF_LIGHT,
            amplitude: a,
            offset: b,
            crlb_path_m: crlb,
            validity,
        }
    }
}
