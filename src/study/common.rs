//! Shared pieces of the studies: the two sources' correlation curves, the paper's Gaussian
//! surrogates, delay sets, and synthetic measurements at a stated SNR.

use crate::depth::delay_set::{delay_set, Scheme};
use crate::depth::reference::ReferenceCurve;
use hw_sim::correlation::Correlation;
use hw_sim::rng::Rng;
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

/// The three delay sets of section IV-B.
pub const SETS: [&str; 3] = ["uniform", "random", "sparse ruler"];

/// Delay set `name` of `m` delays over [0, window], snapped to `grid` seconds.
pub fn delays(name: &str, m: usize, window: f64, grid: f64, seed: u64) -> Vec<f64> {
    let scheme = match name {
        "uniform" => Scheme::Uniform,
        "random" => Scheme::Random { seed },
        _ => Scheme::SparseRuler,
    };
    delay_set(&scheme, m, 0.0, window, 1e-3)
        .expect("valid set")
        .iter()
        .map(|d| (d.seconds() / grid).round() * grid)
        .collect()
}

/// Samples a C(s_i - tau) + b + noise at measurement SNR `snr_db` (mean s^2 / sigma^2);
/// returns the samples and sigma.
pub fn measure(
    r: &ReferenceCurve,
    delays: &[f64],
    tau: f64,
    a: f64,
    b: f64,
    snr_db: f64,
    rng: &mut Rng,
) -> (Vec<f64>, f64) {
    let clean: Vec<f64> = delays.iter().map(|&s| a * r.eval(s - tau) + b).collect();
    let p = clean.iter().map(|v| v * v).sum::<f64>() / clean.len() as f64;
    let sigma = (p / 10f64.powf(snr_db / 10.0)).sqrt();
    (
        clean.iter().map(|v| v + sigma * rng.normal()).collect(),
        sigma,
    )
}

/// 10 log10 of a length in metres, the paper's dB; exact zeros are reported as -300 dB.
pub fn db(metres: f64) -> f64 {
    if metres > 0.0 {
        10.0 * metres.log10()
    } else if metres == 0.0 {
        -300.0
    } else {
        f64::NAN
    }
}
