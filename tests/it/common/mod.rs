//! What the test modules share: `run` (the `pptof` binary), `webdriver` (a headless
//! Chromium), and the reference curves of both sources from the forward model (the same
//! curves the studies use: `pptof::study::common::Source::model`).

pub mod run;
pub mod webdriver;

use pptof::depth::reference::ReferenceCurve;
use pptof::study::common::Source;

/// OpenVLC's curve over +-600 ns at 0.5 ns.
pub fn openvlc() -> ReferenceCurve {
    Source::OpenVlc.model().0
}

/// LiFiMAX's curve (512-symbol record) over +-100 ns at 20 ps.
pub fn lifimax() -> ReferenceCurve {
    Source::LiFiMax.model().0
}
