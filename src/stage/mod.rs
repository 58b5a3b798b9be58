//! The depth stage: one raw sweep in, one depth frame out (ARCHITECTURE.md's data flow). The
//! daemon's worker threads and `pptof replay` run this same code, so a recorded session
//! reprocesses to the frames the daemon served.
//!
//! A worker keeps its buffers (the estimator's plan and scratch, the f64 frame, the f32
//! outputs) from sweep to sweep: after the first sweep of a delay set it allocates nothing.
//! The geometry (eqs. 20-22) runs only when someone wants `depth`.
//!
//! **Imports:** `depth` and the layers below it, `pptof-base`, and `pptof-protocol` (its
//! `Setup`, and the wire format a frame is encoded into); the simulator only in `setup`
//! (a setup's bench geometry is a scene file's text).

pub mod clock;
mod encode;
mod mask;
pub mod pool;
pub mod setup;
pub use mask::{mask_from_runs, mask_runs};
use pptof_protocol::setup::{Setup, StageEstimator};

pub use encode::PayloadPart;

use crate::acquisition::{BenchTime, RawSweep};
use crate::depth::frame::NOT_NEEDED;
use crate::depth::frame::{
    clear_invalid, mark_no_light, DepthFrame, Estimator, OutputSlices, Samples, Scratch, Sigma,
};
use crate::depth::matched_filter::PaperPlan;
use crate::depth::ml::{MlParams, MlPlan};
use crate::depth::noise::{NoiseSource, SensorNoise};
use crate::depth::placement::Placement;
use crate::depth::reference::ReferenceCurve;
use crate::depth::steady_light;
use crate::depth::{Offset, Validity};
use crate::device::delay::DelayPs;
use pptof_protocol::wire::{self, Drops};
use std::sync::Arc;
use std::time::Instant;

/// Why a sweep could not be turned into depth.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StageError {
    #[error("reference curve: {0}")]
    Reference(String),
    #[error("scene: {0}")]
    Scene(String),
    #[error("delay set {delays:?} ps: {message}")]
    Plan { delays: Vec<u32>, message: String },
    #[error("the sweep is {got:?} pixels, the bench geometry {want:?}")]
    Size {
        want: (usize, usize),
        got: (usize, usize),
    },
}

/// The immutable part of a stage, shared by its workers.
#[derive(Debug)]
pub struct Stage {
    pub setup: Setup,
    /// The setup's noise model, as the depth code takes it.
    pub noise: Option<SensorNoise>,
    reference: ReferenceCurve,
    placement: Option<Placement>,
    /// The pixel mask (true: needed), if the setup has one.
    needed: Option<Vec<bool>>,
}

impl Stage {
    /// The delays tau (s) the scene's surfaces can produce, for the distant-hypothesis
    /// test: the paths of z-depths in `surfaces_m` (from 0 to beyond every lag when not
    /// given) through the bench geometry; None without one.
    pub fn surface_delays(&self) -> Option<(f64, f64)> {
        let p = self.placement.as_ref()?;
        let [near, far] = self.setup.surfaces_m.unwrap_or([0.0, f64::INFINITY]);
        let (lo, hi) = p.path_bounds(near, far);
        let c = pptof_base::units::SPEED_OF_LIGHT;
        Some((lo / c, hi / c))
    }

    pub fn new(setup: Setup) -> Result<Stage, StageError> {
        let rows: Vec<f64> = setup.reference.iter().flatten().copied().collect();
        let reference =
            ReferenceCurve::from_rows(&rows).map_err(|e| StageError::Reference(e.to_string()))?;
        let placement = setup::placement(&setup).map_err(StageError::Scene)?;
        let noise = setup.noise.map(SensorNoise::from);
        let needed = setup.mask_runs.as_deref().map(mask_from_runs);
        if let (Some(m), Some(p)) = (&needed, &placement) {
            if m.len() != p.width * p.height {
                return Err(StageError::Scene(format!(
                    "the pixel mask has {} pixels, the camera {} x {}",
                    m.len(),
                    p.width,
                    p.height
                )));
            }
        }
        Ok(Stage {
            setup,
            noise,
            reference,
            placement,
            needed,
        })
    }

    pub fn reference(&self) -> &ReferenceCurve {
        &self.reference
    }

    pub fn placement(&self) -> Option<&Placement> {
        self.placement.as_ref()
    }
}

/// One depth frame's outputs and metadata, reused from frame to frame.
#[derive(Debug, Clone, Default)]
pub struct DepthOutput {
    pub sequence: u64,
    pub timestamp_ns: u64,
    pub sweep: String,
    pub delays_ps: Vec<u32>,
    pub board_sequences: [u32; 2],
    pub width: usize,
    pub height: usize,
    pub depth_offset_m: f64,
    /// Board and depth-stage drops at the time of this frame (client drops are per client).
    pub drops: Drops,
    /// When the sweep's last raw frame arrived.
    pub completed: Option<Instant>,
    /// Milliseconds the estimator took.
    pub estimate_ms: f64,
    /// Where the frame's noise level (its CRLB and detection) came from.
    pub noise: Option<NoiseSource>,
    /// The sweep's raw frames and bench time.
    pub bench: BenchTime,
    /// A target sweep's plan and the error this frame achieves by its bounds (the daemon
    /// sets them; see `wire::FrameHeader`).
    pub plan: Option<Arc<serde_json::Value>>,
    pub achieved_m: Option<f64>,
    /// With the multipath bound: the valid pixels it bounded and resolved this frame.
    pub multipath: Option<[u64; 2]>,
    /// z-depth, m, NaN where invalid; empty when the geometry was not asked for.
    pub depth: Vec<f32>,
    /// The stage can place points but nobody wanted them when this sweep was processed:
    /// `depth` is empty although a scene is configured.
    pub depth_left_out: bool,
    /// Total path c tau, m (d_o included), NaN where invalid.
    pub path: Vec<f32>,
    pub amplitude: Vec<f32>,
    /// Validity codes (docs/depth.md).
    pub validity: Vec<u8>,
    /// CRLB of the path, m.
    pub crlb: Vec<f32>,
}

/// Base pointers of a [`DepthOutput`]'s per-pixel arrays, for the threads that finish a
/// frame's blocks (`depth` null when the z-depth is not asked for).
struct WireArrays {
    depth: *mut f32,
    path: *mut f32,
    amplitude: *mut f32,
    crlb: *mut f32,
    validity: *mut u8,
}

// SAFETY: the threads given a `WireArrays` write disjoint blocks of the arrays, which the
// worker that owns them keeps alive and does not touch until every block is finished.
unsafe impl Sync for WireArrays {}

/// One block's slices of the wire arrays: depth, path, amplitude, CRLB, validity.
type WireBlock<'a> = (
    &'a mut [f32],
    &'a mut [f32],
    &'a mut [f32],
    &'a mut [f32],
    &'a mut [u8],
);

impl WireArrays {
    /// Pixels `first..first + len` of each array (depth empty when null).
    ///
    /// # Safety
    /// The arrays must hold `first + len` elements (depth: or be null), and no other live
    /// slice may overlap the block.
    #[allow(clippy::mut_from_ref)]
    unsafe fn block(&self, first: usize, len: usize) -> WireBlock<'_> {
        let part = |p: *mut f32| std::slice::from_raw_parts_mut(p.add(first), len);
        (
            if self.depth.is_null() {
                &mut []
            } else {
                part(self.depth)
            },
            part(self.path),
            part(self.amplitude),
            part(self.crlb),
            std::slice::from_raw_parts_mut(self.validity.add(first), len),
        )
    }
}

/// Which outputs a reader wants, in the order of [`wire::OUTPUTS`].
pub type Wanted = [bool; 5];

/// Parse output names; an unknown one is returned as the error.
pub fn parse_outputs(names: &[String]) -> Result<(Wanted, bool), String> {
    let mut w = [false; 5];
    let mut raw = false;
    for n in names {
        match wire::OUTPUTS.iter().position(|o| o == n) {
            Some(i) => w[i] = true,
            None if n == "raw" => raw = true,
            None => {
                return Err(format!(
                    "unknown output {n:?}; allowed: {}, raw",
                    wire::OUTPUTS.join(", ")
                ))
            }
        }
    }
    Ok((w, raw))
}

/// Size `out`'s per-pixel arrays for `n` pixels (the z-depth only `with_depth`; without,
/// it keeps its capacity). Every element is overwritten by the frame that follows, so this
/// makes no pass over them once the buffers have grown to the frame, and allocates nothing
/// then.
fn size_output(out: &mut DepthOutput, n: usize, with_depth: bool) {
    for v in [&mut out.path, &mut out.amplitude, &mut out.crlb] {
        v.resize(n, f32::NAN);
    }
    out.validity.resize(n, 0);
    out.depth.resize(if with_depth { n } else { 0 }, f32::NAN);
}

/// A depth worker: the stage plus its own plan, scratch and buffers.
pub struct Worker {
    stage: Arc<Stage>,
    plan: Option<(Vec<DelayPs>, Estimator, Vec<Scratch>)>,
    frame: DepthFrame,
    /// Helper threads for the frame's other chunks (none with one thread per frame).
    pool: Option<pool::Pool>,
    /// Estimators built so far (one per new delay set).
    plans_built: u64,
    /// Each pixel's noise from the model, DN (reused frame to frame).
    sigma: Vec<f64>,
}

impl Worker {
    /// The stage this worker runs.
    pub fn stage(&self) -> &Arc<Stage> {
        &self.stage
    }

    pub fn new(stage: Arc<Stage>) -> Worker {
        Worker {
            stage,
            plan: None,
            frame: DepthFrame::new(0, 0),
            pool: None,
            plans_built: 0,
            sigma: Vec::new(),
        }
    }

    /// Build the estimator (and start the helper threads) for sweeps with these
    /// acknowledged delays and frames of `width` x `height`, and size the worker's frame
    /// and `out` for them (the z-depth too wherever a scene is configured, since a client
    /// may ask for it), ahead of the first sweep, so its depth frame waits neither for the
    /// plan nor for fresh memory. A sweep with other delays or another size still gets its
    /// own when it arrives.
    pub fn prepare(
        &mut self,
        delays: &[DelayPs],
        (width, height): (usize, usize),
        out: &mut DepthOutput,
    ) -> Result<(), StageError> {
        self.plan(delays)?;
        if (self.frame.width, self.frame.height) != (width, height) {
            self.frame = DepthFrame::new(width, height);
        }
        size_output(out, width * height, self.stage.placement.is_some());
        out.delays_ps.reserve(delays.len());
        if self.stage.noise.is_some() {
            self.sigma.resize(width * height, 0.0);
        }
        Ok(())
    }

    /// How many estimators this worker has built (one per new delay set).
    pub fn plans_built(&self) -> u64 {
        self.plans_built
    }

    /// The estimator for this delay set, built once per set.
    fn plan(&mut self, delays: &[DelayPs]) -> Result<(), StageError> {
        if self.plan.as_ref().is_some_and(|(d, _, _)| d == delays) {
            return Ok(());
        }
        let s = &self.stage.setup;
        let secs: Vec<f64> = delays.iter().map(|d| d.seconds()).collect();
        let offset = if s.zero_offset {
            Offset::Zero
        } else {
            Offset::Free
        };
        let fail = |e: crate::depth::ml::PlanError| StageError::Plan {
            delays: delays.iter().map(|d| d.0).collect(),
            message: e.to_string(),
        };
        let est = match s.estimator {
            StageEstimator::Ml => Estimator::Ml(
                MlPlan::new(
                    &self.stage.reference,
                    &secs,
                    &MlParams {
                        offset,
                        false_alarm: match s.noise {
                            Some(_) => s.modulation_false_alarm,
                            None => s.false_alarm,
                        },
                        fit_false_alarm: s.mixed_false_alarm,
                        distant_false_alarm: s.ambiguity_false_alarm,
                        distant_range_s: self.stage.surface_delays(),
                        gain_margin: crate::depth::ml::GAIN_MARGIN,
                        multipath_rate: s.multipath_rate,
                        ..MlParams::default()
                    },
                )
                .map_err(fail)
                .inspect(|plan| {
                    if let Some((rho, snr)) = plan.distant_closest().filter(|(r, _)| *r > 0.999) {
                        tracing::warn!(
                            delays_ps = ?delays.iter().map(|d| d.0).collect::<Vec<_>>(),
                            "these delays cannot tell a target from another lobe of the \
                             correlation (a side lobe of a farther surface looks the same, \
                             correlation {rho:.5}): a pixel needs an SNR of {snr:.0} to be \
                             valid, so nearly all will be ambiguous (validity 10); sweep \
                             across the lobe spacing or state [depth] surfaces_m"
                        );
                    }
                })?,
            ),
            StageEstimator::Paper => Estimator::Paper(
                PaperPlan::new(&self.stage.reference, &secs, offset).map_err(fail)?,
            ),
        };
        let threads = if s.threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            s.threads
        };
        let scratch = (0..threads).map(|_| Scratch::new(&est)).collect();
        self.plan = Some((delays.to_vec(), est, scratch));
        self.plans_built += 1;
        if threads > 1 && self.pool.as_ref().is_none_or(|p| p.threads() != threads) {
            let name = std::thread::current()
                .name()
                .unwrap_or("pptof-depth")
                .to_string();
            self.pool = pool::Pool::new(threads - 1, &name).ok();
        }
        Ok(())
    }

    /// Turn `raw` into depth in `out`; with `want_depth` the z-depth is placed too.
    /// Length: one frame's steps in order over its borrowed buffers (noise, estimate, light
    /// tests, the wire arrays).
    pub fn process(
        &mut self,
        raw: &RawSweep,
        want_depth: bool,
        out: &mut DepthOutput,
    ) -> Result<(), StageError> {
        let (w, h) = (raw.width, raw.height);
        let stage = self.stage.clone();
        let placement = stage.placement.as_ref().filter(|_| want_depth);
        out.depth_left_out = stage.placement.is_some() && !want_depth;
        if let Some(p) = placement {
            if (p.width, p.height) != (w, h) {
                return Err(StageError::Size {
                    want: (p.width, p.height),
                    got: (w, h),
                });
            }
        }
        self.plan(&raw.delays)?;
        if (self.frame.width, self.frame.height) != (w, h) {
            self.frame = DepthFrame::new(w, h);
        }
        let (_, est, scratch) = self.plan.as_mut().expect("planned");
        let t0 = Instant::now();
        let n = w * h;
        size_output(out, n, placement.is_some());
        let wire = WireArrays {
            depth: match placement {
                Some(_) => out.depth.as_mut_ptr(),
                None => std::ptr::null_mut(),
            },
            path: out.path.as_mut_ptr(),
            amplitude: out.amplitude.as_mut_ptr(),
            crlb: out.crlb.as_mut_ptr(),
            validity: out.validity.as_mut_ptr(),
        };
        // A block's z-depth (with `want_depth`) and its wire arrays, on the thread that
        // estimated it.
        // The model's sigma from A + B, averaged over the frames of a delay (the fewest
        // any delay had, to err on the safe side), with the light test.
        let sigma = match &stage.noise {
            Some(model) if raw.sum.len() == raw.diff.len() => {
                let frames = raw.sequences.iter().map(Vec::len).min().unwrap_or(1);
                self.sigma.resize(w * h, 0.0);
                model.light_map(&raw.sum, frames, stage.setup.false_alarm, &mut self.sigma);
                // Pixels the mask leaves out are not estimated (whole blocks cost nothing).
                if let Some(needed) = stage.needed.as_ref().filter(|m| m.len() == w * h) {
                    for (s, _) in self.sigma.iter_mut().zip(needed).filter(|(_, &n)| !n) {
                        *s = NOT_NEEDED;
                    }
                }
                out.noise = Some(NoiseSource::Model);
                Sigma::PerPixel(&self.sigma)
            }
            _ => {
                out.noise = Some(NoiseSource::Residual);
                Sigma::Residual
            }
        };
        if let Some(m) = &stage.needed {
            if m.len() != n {
                return Err(StageError::Size {
                    want: (m.len(), 1),
                    got: (w, h),
                });
            }
        }
        let needed = stage.needed.as_deref();
        // The steady-light test, where the noise is the model's.
        let steady_cut = match (sigma, stage.setup.steady_light_false_alarm) {
            (Sigma::PerPixel(_), Some(p)) => steady_light::cut(raw.sum.len() / n.max(1), p),
            _ => f64::INFINITY,
        };
        let finish = |first: usize, o: &mut OutputSlices| {
            if let Sigma::PerPixel(map) = sigma {
                let block = &map[first..first + o.validity.len()];
                mark_no_light(block, o.validity);
                if steady_cut.is_finite()
                    && steady_light::mark(&raw.sum, n, first, block, o.validity, steady_cut) > 0
                {
                    clear_invalid(o.validity, o.path_m, o.crlb_m);
                }
            }
            // With the residual the mask's pixels were estimated; they are still not
            // needed.
            if let (Some(m), Sigma::Residual) = (needed, sigma) {
                let codes = o.validity.iter_mut().zip(&m[first..first + o.path_m.len()]);
                for (v, _) in codes.filter(|(_, &n)| !n) {
                    *v = Validity::NotNeeded as u8;
                }
            }
            // SAFETY: the arrays are n long (sized above) and blocks are disjoint, so this
            // block's parts are written by this call alone.
            let (depth, path, amplitude, crlb, validity) =
                unsafe { wire.block(first, o.path_m.len()) };
            if let Some(p) = placement {
                depth.fill(f32::NAN);
                p.place_block(first, o, |i, _, z| depth[i - first] = z as f32);
            }
            let to32 = |dst: &mut [f32], src: &[f64]| {
                for (d, &v) in dst.iter_mut().zip(src) {
                    *d = v as f32;
                }
            };
            to32(path, o.path_m);
            to32(amplitude, o.amplitude);
            to32(crlb, o.crlb_m);
            validity.copy_from_slice(o.validity);
        };
        let samples = Samples::F32(&raw.diff);
        match &self.pool {
            Some(pool) => pool.run(
                est,
                samples,
                Some(&raw.saturated),
                sigma,
                scratch,
                &mut self.frame,
                &finish,
            ),
            None => {
                est.estimate_frame(
                    samples,
                    Some(&raw.saturated),
                    sigma,
                    &mut scratch[..1],
                    &mut self.frame,
                );
                finish(0, &mut self.frame.slices());
            }
        }
        out.width = w;
        out.height = h;
        out.depth_offset_m = self.stage.setup.depth_offset_m;
        out.delays_ps.clear();
        out.delays_ps.extend(raw.delays.iter().map(|d| d.0));
        // The oldest and newest raw frame: a block sweep's first and last, a rolling
        // window's across its delays.
        let seqs = raw.sequences.iter().flatten().copied();
        out.board_sequences = [seqs.clone().min().unwrap_or(0), seqs.max().unwrap_or(0)];
        out.completed = raw.completed;
        out.bench = raw.bench;
        out.multipath = match est {
            Estimator::Ml(plan) => plan
                .take_multipath_counts()
                .map(|(b, r)| [b as u64, r as u64]),
            _ => None,
        };
        out.estimate_ms = t0.elapsed().as_secs_f64() * 1e3;
        Ok(())
    }
}
