//! A scene's pixels as the sweep planner sees them ([`crate::depth::planner`]): for every
//! lit pixel whose surface lies in the depth range of interest, its amplitude (from a
//! noise-free sweep through the ML estimator, so in the reference's own units), one
//! frame's noise from the scene's sensor (the noise model of docs/depth.md on its A + B)
//! and |dz/dpath| along its ray (the bistatic geometry, eqs. 20-22). `pptof plan` and
//! `pptof study plan` both plan from it.

use crate::depth::estimate::Offset;
use crate::depth::ml::{MlParams, MlPlan};
use crate::depth::noise::SensorNoise;
use crate::depth::placement::Placement;
use crate::depth::planner::{
    dz_dpath, path_span, window_of_paths, Population, Problem, MAX_SAMPLES,
};
use crate::depth::reference::{correlation_rows, default_lag_grid, ReferenceCurve};
use crate::device::delay::{DelayPs, GRID_PS};
use hw_sim::world::{Noise, World};

/// A scene prepared for planning.
pub struct ScenePlanning {
    pub reference: ReferenceCurve,
    pub population: Population,
    /// Taus of the paths the range holds over the planned pixels' rays (s).
    pub taus: Vec<f64>,
    /// The delays that can see the range: every tau's peak +- one main-lobe width, within
    /// the delayer's 0-50 ns, ps.
    pub window_ps: (u32, u32),
    /// Lit pixels of the frame in the range (what the population stands for).
    pub pixels: usize,
    /// The sampled pixels as measured at the scene's exposure: amplitude, mean A + B (DN
    /// above black), |dz/dpath|, and the population's weight, so that
    /// [`ScenePlanning::at_exposure`] can rescale them.
    samples: (Vec<f64>, Vec<f64>, Vec<f64>, f64),
    /// The brightest tap any planned pixel reads over the window at the scene's exposure,
    /// DN above black.
    pub brightest_tap_dn: f64,
    noise: SensorNoise,
}

impl ScenePlanning {
    /// The same scene at `scale` times its exposure: the light (amplitude and A + B) scales
    /// with it, the read noise does not.
    pub fn at_exposure(&self, scale: f64) -> ScenePlanning {
        let (amp, sum, dz, weight) = &self.samples;
        let amp_x: Vec<f64> = amp.iter().map(|a| a * scale).collect();
        let sigma: Vec<f64> = sum
            .iter()
            .map(|&s| self.noise.variance_dn2(s * scale, 1).sqrt())
            .collect();
        ScenePlanning {
            reference: self.reference.clone(),
            population: Population::new(&amp_x, &sigma, dz, *weight),
            taus: self.taus.clone(),
            window_ps: self.window_ps,
            pixels: self.pixels,
            samples: (
                amp_x,
                sum.iter().map(|s| s * scale).collect(),
                dz.clone(),
                *weight,
            ),
            brightest_tap_dn: self.brightest_tap_dn * scale,
            noise: self.noise,
        }
    }

    pub fn problem(&self) -> Problem<'_> {
        Problem {
            reference: &self.reference,
            population: &self.population,
            taus: self.taus.clone(),
            rivals: None,
        }
    }
}

/// The noise model of a simulated world's own sensor, for sums with the black level
/// removed (what `World::sweep` writes).
pub fn world_noise(world: &World) -> SensorNoise {
    SensorNoise {
        electrons_per_dn: world.sensor.electrons_per_dn,
        read_noise_e: world.sensor.read_noise_e,
        dark_offset_dn: 0.0,
        quantized: world.sensor.quantize,
    }
}

/// The daemon's reference for a simulated world (its own correlation on the default grid).
pub fn world_reference(world: &World) -> Result<ReferenceCurve, String> {
    let grid = default_lag_grid(world.source.default_window());
    ReferenceCurve::from_rows(&correlation_rows(
        &world.correlation.table(grid.0, grid.1, grid.2).values,
        grid,
    ))
    .map_err(|e| e.to_string())
}

/// Plan for `world`'s pixels whose true z-depth is in `near..=far` (m), with `noise` the
/// sensor's model (its dark offset is not used: the simulated sums have it removed).
pub fn scene_planning(
    world: &World,
    (near, far): (f64, f64),
    noise: &SensorNoise,
) -> Result<ScenePlanning, String> {
    if !(near.is_finite() && far.is_finite() && 0.0 < near && near < far) {
        return Err(format!(
            "range {near}..{far} m: allowed: 0 < near < far, finite"
        ));
    }
    let reference = world_reference(world)?;
    let placement = Placement::from_scene(&world.scene, None);
    let p = &world.pixels;
    let n = p.width * p.height;
    let in_range: Vec<usize> = (0..n)
        .filter(|&i| p.hit[i] && p.signal_e[i] > 0.0)
        .filter(|&i| (near..=far).contains(&p.truth_depth_m[i]))
        .collect();
    if in_range.is_empty() {
        return Err(format!(
            "no lit pixel of the scene sees a surface between {near} and {far} m"
        ));
    }
    let (lo, hi) = path_span(&placement, in_range.iter().copied(), (near, far));
    let window_ps = window_of_paths(&reference, (lo, hi));
    // The amplitudes: a noise-free sweep of 16 delays over the window, estimated.
    let delays: Vec<f64> = (0..16)
        .map(|j| {
            let ps = window_ps.0 + (window_ps.1 - window_ps.0) * j / 15;
            DelayPs(ps / GRID_PS * GRID_PS).seconds()
        })
        .collect();
    let stride = in_range.len().div_ceil(MAX_SAMPLES).max(1);
    let sample: Vec<usize> = in_range.iter().copied().step_by(stride).collect();
    let sweep = world.sweep(&delays, Noise::None, 0);
    let plan = MlPlan::new(
        &reference,
        &delays,
        &MlParams {
            offset: Offset::Free,
            // Noise-free amplitudes over the window of the paths themselves: no rivals.
            distant_false_alarm: None,
            ..MlParams::default()
        },
    )
    .map_err(|e| e.to_string())?;
    let mut work = vec![0.0; plan.scratch_len()];
    let noise = SensorNoise {
        dark_offset_dn: 0.0,
        ..*noise
    };
    let m = delays.len();
    let (mut amp, mut sigma, mut dz, mut sums) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut samples = vec![0.0; m];
    let mut brightest: f64 = 0.0;
    for &i in &in_range {
        for j in 0..m {
            let (d, s) = (sweep.diff[j * n + i] as f64, sweep.sum[j * n + i] as f64);
            brightest = brightest.max(0.5 * (s + d.abs()));
        }
    }
    for &i in &sample {
        let mut sum = 0.0;
        for (j, v) in samples.iter_mut().enumerate() {
            *v = sweep.diff[j * n + i] as f64;
            sum += sweep.sum[j * n + i] as f64;
        }
        let e = plan.estimate(&samples, Some(1.0), &mut work);
        if !e.validity.is_valid() {
            continue;
        }
        amp.push(e.amplitude);
        sums.push(sum / m as f64);
        sigma.push(noise.variance_dn2(sum / m as f64, 1).sqrt());
        dz.push(dz_dpath(&placement, i, p.truth_depth_m[i]));
    }
    let weight = in_range.len() as f64 / amp.len().max(1) as f64;
    Ok(ScenePlanning {
        reference,
        population: Population::new(&amp, &sigma, &dz, weight),
        taus: Problem::taus_of_paths(lo, hi, 33),
        window_ps,
        pixels: in_range.len(),
        samples: (amp, sums, dz, weight),
        brightest_tap_dn: brightest,
        noise,
    })
}
