//! The planner's population from a depth frame the bench measured: what the daemon plans a
//! `scheme = "target"` sweep from (its last frame), on a real bench or the simulated one.
//!
//! A valid pixel's reported bound is crlb = c g(D, tau) (sigma / a) / sqrt(K) for the
//! frame's delay set D and frames per delay K (`depth::planner`), so its noise-to-amplitude
//! ratio is sigma / a = crlb sqrt(K) / (c g(D, tau)) at its own path: the sensor model and
//! the light the pixel saw are in it already. |dz/dpath| comes from the bench geometry.
//!
//! **At another exposure** ([`FramePlanning::at_exposure`]). With the sensor's noise model
//! the noise splits: one frame's sigma^2 = (A + B - dark) / k + 2 r^2 / k^2 (+ rounding),
//! the model the bound was computed with, so a pixel's A + B above dark is
//! k (sigma^2 - read) exactly, and at s times the exposure the amplitude is s a and the
//! variance s (sigma^2 - read) + read. Without a model (residual noise) the plan stays at
//! the frame's exposure.

use super::{dz_dpath, path_span, window_of_paths, Population, Problem, MAX_SAMPLES};
use crate::depth::crlb::crlb_tau;
use crate::depth::estimate::Offset;
use crate::depth::noise::SensorNoise;
use crate::depth::placement::Placement;
use crate::depth::reference::ReferenceCurve;
use pptof_base::units::SPEED_OF_LIGHT;

/// A measured frame's arrays and how it was taken.
pub struct Measured<'a> {
    /// The frame's acknowledged delays, s.
    pub delays_s: &'a [f64],
    pub frames_per_delay: usize,
    /// Total path (m), its bound (m) and validity codes, H x W.
    pub path: &'a [f32],
    pub crlb: &'a [f32],
    pub validity: &'a [u8],
    /// The fitted amplitude, H x W (the reference's units per DN).
    pub amplitude: &'a [f32],
    /// The noise model the frame's bounds came from (None: residual noise, which does not
    /// split into shot and read noise).
    pub noise: Option<&'a SensorNoise>,
}

/// What a plan from a measured frame starts from.
#[derive(Debug, Clone)]
pub struct FramePlanning {
    pub population: Population,
    pub taus: Vec<f64>,
    /// The delays that can see the range (ps, on the grid).
    pub window_ps: (u32, u32),
    /// Valid pixels of the frame in the range.
    pub pixels: usize,
    /// The sampled pixels at the frame's exposure: amplitude, one frame's shot variance and
    /// read variance (DN^2), |dz/dpath|, and the population's weight; the read variance
    /// `None` without a noise model.
    samples: Samples,
    /// The brightest tap a planned pixel reads, DN above black, at the frame's exposure:
    /// half its A + B plus half its peak |A - B| (NaN without a noise model).
    pub brightest_tap_dn: f64,
}

/// [`FramePlanning`]'s pixels, kept to rescale them.
#[derive(Debug, Clone, Default)]
struct Samples {
    amplitude: Vec<f64>,
    shot: Vec<f64>,
    read: Option<f64>,
    dz: Vec<f64>,
    weight: f64,
}

impl FramePlanning {
    pub fn problem<'a>(&'a self, reference: &'a ReferenceCurve) -> Problem<'a> {
        Problem {
            reference,
            population: &self.population,
            taus: self.taus.clone(),
            rivals: None,
        }
    }

    /// Whether [`FramePlanning::at_exposure`] can rescale (the frame had a noise model).
    pub fn rescales(&self) -> bool {
        self.samples.read.is_some()
    }

    /// The same pixels at `scale` times the frame's exposure; the frame's own population
    /// where it cannot rescale.
    pub fn at_exposure(&self, scale: f64) -> FramePlanning {
        let s = &self.samples;
        let Some(read) = s.read else {
            return self.clone();
        };
        let amp: Vec<f64> = s.amplitude.iter().map(|a| a * scale).collect();
        let sigma: Vec<f64> = s.shot.iter().map(|v| (v * scale + read).sqrt()).collect();
        FramePlanning {
            population: Population::new(&amp, &sigma, &s.dz, s.weight),
            taus: self.taus.clone(),
            window_ps: self.window_ps,
            pixels: self.pixels,
            samples: Samples {
                amplitude: amp,
                shot: s.shot.iter().map(|v| v * scale).collect(),
                read: s.read,
                dz: s.dz.clone(),
                weight: s.weight,
            },
            brightest_tap_dn: self.brightest_tap_dn * scale,
        }
    }
}

/// The valid pixels of `m` whose z-depth is in `near..=far`, as a population.
pub fn from_frame(
    reference: &ReferenceCurve,
    placement: &Placement,
    m: &Measured,
    (near, far): (f64, f64),
) -> Result<FramePlanning, String> {
    let n = m.validity.len();
    if m.path.len() != n
        || m.crlb.len() != n
        || m.amplitude.len() != n
        || placement.width * placement.height != n
    {
        return Err(format!(
            "the frame's arrays ({} pixels) do not match the bench's {} x {}",
            n, placement.width, placement.height
        ));
    }
    let in_range: Vec<(usize, f64)> = (0..n)
        .filter(|&i| m.validity[i] == 0 && m.path[i].is_finite() && m.crlb[i].is_finite())
        .filter_map(|i| {
            let z = placement.depth_of_path(i, m.path[i] as f64)?;
            (near..=far).contains(&z).then_some((i, z))
        })
        .collect();
    if in_range.is_empty() {
        return Err(format!(
            "no valid pixel of the last depth frame lies between {near} and {far} m"
        ));
    }
    let k = (m.frames_per_delay.max(1) as f64).sqrt();
    // sigma / a of one frame at pixel i (the bound's g at a = sigma = 1 over its path).
    let ratio_of = |i: usize| -> Option<f64> {
        let path = m.path[i] as f64;
        let g = crlb_tau(
            reference,
            m.delays_s,
            path / SPEED_OF_LIGHT,
            1.0,
            1.0,
            Offset::Free,
        )?;
        Some(m.crlb[i] as f64 * k / (SPEED_OF_LIGHT * g))
    };
    // One frame's read variance (DN^2) under the model, and so each pixel's shot part.
    let read = m.noise.map(|s| s.variance_dn2(s.dark_offset_dn, 1));
    let peak = reference
        .values()
        .iter()
        .fold(0.0f64, |p, v| p.max(v.abs()));
    let shot_of = |i: usize, ratio: f64| -> f64 {
        let sigma = ratio * m.amplitude[i].abs() as f64;
        read.map_or(f64::NAN, |r| (sigma * sigma - r).max(0.0))
    };
    let brightest = match (read, m.noise) {
        (Some(_), Some(model)) => in_range
            .iter()
            .filter_map(|&(i, _)| {
                let shot = shot_of(i, ratio_of(i)?);
                // A + B above dark is k times the shot variance; A - B peaks at a |C|max.
                Some(0.5 * (shot * model.electrons_per_dn + m.amplitude[i].abs() as f64 * peak))
            })
            .fold(0.0f64, f64::max),
        _ => f64::NAN,
    };
    let stride = in_range.len().div_ceil(MAX_SAMPLES).max(1);
    let mut samples = Samples {
        read,
        ..Samples::default()
    };
    let mut ratios = Vec::new();
    for &(i, z) in in_range.iter().step_by(stride) {
        let Some(ratio) = ratio_of(i) else {
            continue;
        };
        ratios.push(ratio);
        samples.amplitude.push(m.amplitude[i].abs() as f64);
        samples.shot.push(shot_of(i, ratio));
        samples.dz.push(dz_dpath(placement, i, z));
    }
    let (lo, hi) = path_span(placement, in_range.iter().map(|&(i, _)| i), (near, far));
    samples.weight = in_range.len() as f64 / ratios.len().max(1) as f64;
    Ok(FramePlanning {
        population: Population::new(
            &vec![1.0; ratios.len()],
            &ratios,
            &samples.dz,
            samples.weight,
        ),
        taus: Problem::taus_of_paths(lo, hi, 33),
        window_ps: window_of_paths(reference, (lo, hi)),
        pixels: in_range.len(),
        samples,
        brightest_tap_dn: brightest,
    })
}

/// Most pixels [`achieved`] weighs.
const ACHIEVED_SAMPLES: usize = 2_000;

/// The statistic `q` of |z error| a frame achieves by its own bounds: over its valid pixels
/// whose z-depth is in `near..=far`, the quantile of |N(0, (crlb |dz/dpath|)^2)| (m);
/// `None` with no such pixel. What the frames of a plan say of themselves, beside what the
/// plan predicted.
pub fn achieved(
    placement: &Placement,
    path: &[f32],
    crlb: &[f32],
    validity: &[u8],
    (near, far): (f64, f64),
    q: super::Quantile,
) -> Option<f64> {
    let n = validity.len().min(path.len()).min(crlb.len());
    let in_range: Vec<(usize, f64)> = (0..n)
        .filter(|&i| validity[i] == 0 && path[i].is_finite() && crlb[i].is_finite())
        .filter_map(|i| {
            let z = placement.depth_of_path(i, path[i] as f64)?;
            (near..=far).contains(&z).then_some((i, z))
        })
        .collect();
    if in_range.is_empty() {
        return None;
    }
    let stride = in_range.len().div_ceil(ACHIEVED_SAMPLES).max(1);
    let (mut bound, mut dz) = (Vec::new(), Vec::new());
    for &(i, z) in in_range.iter().step_by(stride) {
        // Population's factor is c s |dz| / a: with a = c and s = crlb it is crlb |dz|.
        bound.push(crlb[i] as f64);
        dz.push(dz_dpath(placement, i, z));
    }
    let weight = in_range.len() as f64 / bound.len() as f64;
    let pop = Population::new(&vec![SPEED_OF_LIGHT; bound.len()], &bound, &dz, weight);
    (!pop.is_empty()).then(|| pop.quantile_factor(q))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::depth::model_curves::Source;
    use crate::depth::planner::Quantile;
    use hw_sim::scene::SceneConfig;

    const FRAMES_PER_DELAY: usize = 4;

    /// A frame of the Boehler bench as the estimator would report it with the sensor
    /// model `noise` at `scale` times some exposure: every 53rd pixel valid at a z-depth
    /// of 0.24-0.28 m with an amplitude and an A + B above dark that vary from pixel to
    /// pixel, its bound c g(D, tau) sigma / a / sqrt(K) from that light.
    fn frame(
        placement: &Placement,
        reference: &ReferenceCurve,
        delays_s: &[f64],
        noise: &SensorNoise,
        scale: f64,
    ) -> (Vec<f32>, Vec<f32>, Vec<u8>, Vec<f32>) {
        let n = placement.width * placement.height;
        let (mut path, mut crlb) = (vec![f32::NAN; n], vec![f32::NAN; n]);
        let (mut validity, mut amplitude) = (vec![1u8; n], vec![0f32; n]);
        for i in (0..n).step_by(53) {
            let z = 0.24 + 0.04 * (i % 7) as f64 / 6.0;
            let p = placement.path_at_depth(i, z);
            let a = scale * (20.0 + (i % 11) as f64);
            let sum_dn = scale * (800.0 + 300.0 * (i % 5) as f64);
            let sigma = noise.variance_dn2(noise.dark_offset_dn + sum_dn, 1).sqrt();
            let g = crlb_tau(
                reference,
                delays_s,
                p / SPEED_OF_LIGHT,
                1.0,
                1.0,
                Offset::Free,
            )
            .unwrap();
            path[i] = p as f32;
            crlb[i] = (SPEED_OF_LIGHT * g * sigma / a / (FRAMES_PER_DELAY as f64).sqrt()) as f32;
            validity[i] = 0;
            amplitude[i] = a as f32;
        }
        (path, crlb, validity, amplitude)
    }

    /// Rescaling a measured frame to s times its exposure gives the population a frame
    /// taken at that exposure would (the amplitude s a, the shot variance s times, the
    /// read noise the same): the same quantiles, and the brightest tap s times; without a
    /// noise model the frame's own population is kept.
    #[test]
    fn a_frame_at_another_exposure_is_what_that_exposure_would_measure() {
        let cfg = SceneConfig::parse(
            include_str!("../../../config/scenes/lifimax-25cm.toml"),
            std::path::Path::new("lifimax-25cm.toml"),
        )
        .unwrap();
        let placement = Placement::from_scene(&cfg, None);
        let (reference, _) = Source::LiFiMax.model();
        let (lo, hi) = placement.path_bounds(0.24, 0.28);
        let window = window_of_paths(&reference, (lo, hi));
        let delays_s: Vec<f64> = Problem::uniform(6, window)
            .iter()
            .map(|d| d.0 as f64 * 1e-12)
            .collect();
        let noise = SensorNoise::default();
        let plan_of = |scale: f64, model: Option<&SensorNoise>| {
            let (path, crlb, validity, amplitude) =
                frame(&placement, &reference, &delays_s, &noise, scale);
            let m = Measured {
                delays_s: &delays_s,
                frames_per_delay: FRAMES_PER_DELAY,
                path: &path,
                crlb: &crlb,
                validity: &validity,
                amplitude: &amplitude,
                noise: model,
            };
            from_frame(&reference, &placement, &m, (0.24, 0.28)).unwrap()
        };
        let here = plan_of(1.0, Some(&noise));
        assert!(here.rescales());
        // The brightest tap, from the light the frame was made with.
        let peak = reference
            .values()
            .iter()
            .fold(0.0f64, |p, v| p.max(v.abs()));
        let n = placement.width * placement.height;
        let brightest = (0..n)
            .step_by(53)
            .map(|i| 0.5 * (800.0 + 300.0 * (i % 5) as f64 + (20.0 + (i % 11) as f64) * peak))
            .fold(0.0f64, f64::max);
        assert!(
            (here.brightest_tap_dn / brightest - 1.0).abs() < 1e-4,
            "{} vs {brightest}",
            here.brightest_tap_dn
        );
        for scale in [0.25, 2.0, 7.5] {
            let rescaled = here.at_exposure(scale);
            let taken = plan_of(scale, Some(&noise));
            assert_eq!(rescaled.pixels, taken.pixels);
            for q in [Quantile::Median, Quantile::P99, Quantile::MAX] {
                let (a, b) = (
                    rescaled.population.quantile_factor(q),
                    taken.population.quantile_factor(q),
                );
                assert!((a / b - 1.0).abs() < 1e-4, "x{scale} {q:?}: {a} vs {b}");
                let before = here.population.quantile_factor(q);
                // More light, a smaller error; less, a larger one.
                assert_eq!(a < before, scale > 1.0, "x{scale} {q:?}");
            }
            assert!(
                (rescaled.brightest_tap_dn / taken.brightest_tap_dn - 1.0).abs() < 1e-4,
                "x{scale}"
            );
        }
        let residual = plan_of(1.0, None);
        assert!(!residual.rescales() && residual.brightest_tap_dn.is_nan());
        let kept = residual.at_exposure(2.0);
        assert_eq!(
            kept.population.quantile_factor(Quantile::P99),
            residual.population.quantile_factor(Quantile::P99)
        );
    }
}
