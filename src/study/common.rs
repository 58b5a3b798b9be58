//! Shared pieces of the studies: the two sources' correlation curves, the paper's Gaussian
//! surrogates, delay sets, and synthetic measurements at a stated SNR.

use crate::depth::delay_set::{delay_set, Scheme};
use crate::depth::reference::ReferenceCurve;
use hw_sim::rng::Rng;

pub use crate::depth::model_curves::Source;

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
