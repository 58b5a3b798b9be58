//! `pptof depth --multipath`: the argument and the JSON line's counts.

use crate::depth::frame::Estimator;

/// Whether the one-echo estimate is bounded against later returns in the main lobe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MultipathArg {
    /// The one-echo estimate as it is.
    Off,
    /// The multipath bound (docs/depth.md, "Multipath"): the bound widened to cover a
    /// later return the samples cannot exclude, at --multipath-rate.
    Bound,
}

/// The JSON line's `"multipath"` member (with its leading comma) for the frame just
/// estimated: the pixels the bound met and resolved; empty without the bound.
pub fn multipath_note(estimator: &Estimator, rate: f64) -> String {
    match estimator {
        Estimator::Ml(plan) => plan.take_multipath_counts().map(|(bounded, resolved)| {
            format!(
                ", \"multipath\": {{\"rate\": {rate:e}, \"bounded\": {bounded}, \"resolved\": {resolved}}}"
            )
        }),
        _ => None,
    }
    .unwrap_or_default()
}
