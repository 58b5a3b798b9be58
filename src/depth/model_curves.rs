//! The two lamps' reference curves as the forward model gives them, and the paper's
//! Gaussian surrogates of them (section VI-B): the curves the studies, the benchmarks and
//! the estimators' tests run on.

use crate::depth::reference::ReferenceCurve;
use hw_sim::correlation::Correlation;
use hw_sim::threshold::ThresholdCircuit;

/// The sources the studies compare.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    OpenVlc,
    LiFiMax,
}

impl Source {
    pub const ALL: [Source; 2] = [Source::OpenVlc, Source::LiFiMax];

    pub fn name(self) -> &'static str {
        match self {
            Source::OpenVlc => "openvlc",
            Source::LiFiMax => "lifimax",
        }
    }

    /// The forward model's curve (threshold at the mean), and a window its main lobe fills.
    pub fn model(self) -> (ReferenceCurve, f64) {
        let th = ThresholdCircuit {
            volts_per_unit: 1.0,
            threshold_v: 0.0,
            amplitude_v: 1.8,
            noise_v: 0.0,
            jitter_s: 0.0,
            seed: 0,
        };
        let (light, half, step, window): (_, f64, f64, f64) = match self {
            Source::OpenVlc => (
                hw_sim::openvlc::OpenVlc::default().light(),
                600e-9,
                0.5e-9,
                600e-9,
            ),
            Source::LiFiMax => (
                hw_sim::lifimax::LiFiMax {
                    symbols: 512,
                    ..Default::default()
                }
                .light(),
                100e-9,
                20e-12,
                10e-9,
            ),
        };
        let c = Correlation::new(&light, &th.reference(&light));
        let n = (2.0 * half / step).round() as usize + 1;
        let t = c.table(-half, step, n);
        (
            ReferenceCurve::new((0..n).map(|i| t.lag(i)).collect(), t.values).expect("model curve"),
            window,
        )
    }

    /// The paper's own setting (section VI-B): a Gaussian pulse of sigma 44.8 ns (OpenVLC) or
    /// 10 ns (LiFiMAX) on a sample grid (1 ns, 0.2 ns), swept by delays spanning +-4 sigma.
    /// Returns the curve, the window and the grid step.
    pub fn paper_setting(self) -> (ReferenceCurve, f64, f64) {
        let (sd, grid): (f64, f64) = match self {
            Source::OpenVlc => (44.8e-9, 1e-9),
            Source::LiFiMax => (10e-9, 0.2e-9),
        };
        let half = 16.0 * sd;
        let n = (2.0 * half / grid).round() as usize + 1;
        let c = ReferenceCurve::from_fn(-half, half, n, |x| (-0.5 * (x / sd).powi(2)).exp())
            .expect("gaussian");
        (c, 8.0 * sd, grid)
    }
}
