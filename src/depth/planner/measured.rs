//! The planner's population from a depth frame the bench measured: what the daemon plans a
//! `scheme = "target"` sweep from (its last frame), on a real bench or the simulated one.
//!
//! A valid pixel's reported bound is crlb = c g(D, tau) (sigma / a) / sqrt(K) for the
//! frame's delay set D and frames per delay K (`depth::planner`), so its noise-to-amplitude
//! ratio is sigma / a = crlb sqrt(K) / (c g(D, tau)) at its own path: the sensor model and
//! the light the pixel saw are in it already. |dz/dpath| comes from the bench geometry.

use super::{dz_dpath, path_span, window_of_paths, Population, Problem, MAX_SAMPLES};
use crate::depth::crlb::crlb_tau;
use crate::depth::estimate::Offset;
use crate::depth::placement::Placement;
use crate::depth::reference::ReferenceCurve;
use hw_sim::units::SPEED_OF_LIGHT;

/// A measured frame's arrays and how it was taken.
pub struct Measured<'a> {
    /// The frame's acknowledged delays, s.
    pub delays_s: &'a [f64],
    pub frames_per_delay: usize,
    /// Total path (m), its bound (m) and validity codes, H x W.
    pub path: &'a [f32],
    pub crlb: &'a [f32],
    pub validity: &'a [u8],
}

/// What a plan from a measured frame starts from.
pub struct FramePlanning {
    pub population: Population,
    pub taus: Vec<f64>,
    /// The delays that can see the range (ps, on the grid).
    pub window_ps: (u32, u32),
    /// Valid pixels of the frame in the range.
    pub pixels: usize,
}

impl FramePlanning {
    pub fn problem<'a>(&'a self, reference: &'a ReferenceCurve) -> Problem<'a> {
        Problem {
            reference,
            population: &self.population,
            taus: self.taus.clone(),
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
    if m.path.len() != n || m.crlb.len() != n || placement.width * placement.height != n {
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
    let stride = in_range.len().div_ceil(MAX_SAMPLES).max(1);
    let k = (m.frames_per_delay.max(1) as f64).sqrt();
    let (mut ratio, mut dz) = (Vec::new(), Vec::new());
    for &(i, z) in in_range.iter().step_by(stride) {
        let path = m.path[i] as f64;
        let Some(g) = crlb_tau(
            reference,
            m.delays_s,
            path / SPEED_OF_LIGHT,
            1.0,
            1.0,
            Offset::Free,
        ) else {
            continue;
        };
        ratio.push(m.crlb[i] as f64 * k / (SPEED_OF_LIGHT * g));
        dz.push(dz_dpath(placement, i, z));
    }
    let (lo, hi) = path_span(placement, in_range.iter().map(|&(i, _)| i), (near, far));
    let weight = in_range.len() as f64 / ratio.len().max(1) as f64;
    Ok(FramePlanning {
        population: Population::new(&vec![1.0; ratio.len()], &ratio, &dz, weight),
        taus: Problem::taus_of_paths(lo, hi, 33),
        window_ps: window_of_paths(reference, (lo, hi)),
        pixels: in_range.len(),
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
