//! Shared pieces of the studies: the two sources' correlation curves, the paper's Gaussian
//! surrogates, delay sets, and synthetic measurements at a stated SNR.

use super::population::world_noise;
use crate::depth::delay_set::{delay_set, Scheme};
use crate::depth::frame::{mark_no_light, DepthFrame, Estimator, Samples, Scratch, Sigma};
use crate::depth::ml::{MlParams, MlPlan};
use crate::depth::reference::ReferenceCurve;
use hw_sim::world::{Sweep, World};
use pptof_base::rng::Rng;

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

/// The delays (s) of the paths the world's surfaces have, the shortest to the longest
/// pixel's; None where no pixel sees a surface.
pub fn surface_delays(world: &World) -> Option<(f64, f64)> {
    let (lo, hi) = world
        .pixels
        .truth_path_m
        .iter()
        .filter(|p| p.is_finite() && **p > 0.0)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &p| {
            (a.min(p), b.max(p))
        });
    let c = pptof_base::units::SPEED_OF_LIGHT;
    (lo <= hi).then_some((lo / c, hi / c))
}

/// A simulated sweep (`frames` frames averaged per delay) estimated as the daemon does: the
/// ML estimator with the fit test for mixed pixels and the distant-hypothesis test over the
/// paths the world's surfaces have (as a lab states its room in `[depth] surfaces_m`),
/// each pixel's sigma from the world's own sensor model on its A + B, and the light test
/// (unlit pixels are code 7).
pub fn estimate_simulated(
    world: &World,
    reference: &ReferenceCurve,
    delays_s: &[f64],
    sweep: &Sweep,
    frames: usize,
) -> DepthFrame {
    let (w, h) = (world.pixels.width, world.pixels.height);
    let mut sigma = vec![0.0; w * h];
    world_noise(world).light_map(&sweep.sum, frames, 1e-6, &mut sigma);
    let params = MlParams {
        fit_false_alarm: Some(1e-4),
        distant_false_alarm: Some(1e-6),
        distant_range_s: surface_delays(world),
        ..MlParams::default()
    };
    let est = Estimator::Ml(MlPlan::new(reference, delays_s, &params).expect("a valid delay set"));
    let mut frame = DepthFrame::new(w, h);
    let mut scratch = vec![Scratch::new(&est), Scratch::new(&est)];
    est.estimate_frame(
        Samples::F32(&sweep.diff),
        None,
        Sigma::PerPixel(&sigma),
        &mut scratch,
        &mut frame,
    );
    mark_no_light(&sigma, &mut frame.validity);
    frame
}
