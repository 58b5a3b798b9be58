//! The delays tau a plan searches: the window where the correlation peak lies among the
//! swept delays, and half a main lobe either side of it (the `ml` and matched-filter plans
//! share it).

use super::PlanError;
use crate::depth::reference::ReferenceCurve;

/// The delays tau a plan searches, seconds, for finite `delays` against `reference`.
pub(crate) struct SearchRange {
    /// tau for which the correlation peak s = tau + peak lies in [smin, smax].
    pub inside: (f64, f64),
    /// `inside` widened by half a main lobe on each side (so a peak just outside is seen
    /// as such), cut to the tau that keep every s_i - tau in the reference's domain.
    pub range: (f64, f64),
    /// The first and last delay.
    pub smin: f64,
    pub smax: f64,
}

impl SearchRange {
    pub(crate) fn new(reference: &ReferenceCurve, delays: &[f64]) -> Result<Self, PlanError> {
        let smin = delays.iter().copied().fold(f64::INFINITY, f64::min);
        let smax = delays.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = reference.domain();
        let lobe = reference.main_lobe_width();
        let peak = reference.peak_lag();
        let inside = (smin - peak, smax - peak);
        let want = (inside.0 - 0.5 * lobe, inside.1 + 0.5 * lobe);
        let feasible = (smax - hi, smin - lo);
        let range = (want.0.max(feasible.0), want.1.min(feasible.1));
        if range.1.is_nan() || range.0.is_nan() || range.1 <= range.0 {
            return Err(PlanError::ReferenceTooShort { lo, hi, smin, smax });
        }
        Ok(SearchRange {
            inside,
            range,
            smin,
            smax,
        })
    }
}
