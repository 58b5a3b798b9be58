//! Depth for whole frames: an estimator applied to every pixel of an M x H x W sweep.
//!
//! The kernel [`Estimator::estimate_pixels`] works on a range of pixels with scratch and
//! outputs supplied by the caller, allocating nothing, so a worker thread can run it frame
//! after frame; [`Estimator::estimate_frame`] splits a frame over the machine's cores.

use super::estimate::{PixelEstimate, Validity};
pub use super::inputs::{Samples, Sigma, NOT_NEEDED};
pub use super::marks::{clear_invalid, mark_no_light};
use super::matched_filter::PaperPlan;
use super::ml::{gather_lanes_f32, LaneResults, MlPlan, PixelResults, WideResults, LANES, WIDE};
use distant::distant;
use std::sync::{Mutex, PoisonError};

/// A per-pixel estimator ready for one delay set.
#[derive(Debug, Clone)]
pub enum Estimator {
    /// Maximum likelihood (also with a fitted parametric model as its reference).
    Ml(MlPlan),
    /// The paper's matched filter, eqs. 16-19.
    Paper(PaperPlan),
}

/// Depth results for a frame, row-major H x W.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthFrame {
    pub width: usize,
    pub height: usize,
    /// Total path, metres; NaN where invalid.
    pub path_m: Vec<f64>,
    pub amplitude: Vec<f64>,
    pub offset: Vec<f64>,
    /// CRLB of the path, metres; NaN where unknown or invalid.
    pub crlb_m: Vec<f64>,
    /// [`Validity`] codes.
    pub validity: Vec<u8>,
}

impl DepthFrame {
    /// Every pixel's outputs as slices.
    pub fn slices(&mut self) -> OutputSlices<'_> {
        OutputSlices {
            path_m: &mut self.path_m,
            amplitude: &mut self.amplitude,
            offset: &mut self.offset,
            crlb_m: &mut self.crlb_m,
            validity: &mut self.validity,
        }
    }

    /// An empty frame of the given size (every pixel "no signal").
    pub fn new(width: usize, height: usize) -> DepthFrame {
        let n = width * height;
        DepthFrame {
            width,
            height,
            path_m: vec![f64::NAN; n],
            amplitude: written(n, 0.0),
            offset: written(n, 0.0),
            crlb_m: vec![f64::NAN; n],
            validity: vec![Validity::NoSignal as u8; n],
        }
    }

    /// Fraction of valid pixels.
    pub fn valid_fraction(&self) -> f64 {
        let n = self.validity.len().max(1);
        self.validity
            .iter()
            .filter(|&&v| v == Validity::Valid as u8)
            .count() as f64
            / n as f64
    }
}

/// `n` copies of `v`, every one written now. `vec![0.0; n]` takes zeroed pages from the
/// system, which are mapped only when first written, so a frame's first estimate would
/// take those page faults (600 for a 640x240 frame's two arrays). The value goes through
/// `black_box` because the compiler turns an allocation filled with zeros back into a
/// zeroed allocation.
fn written(n: usize, v: f64) -> Vec<f64> {
    let mut a = Vec::with_capacity(n);
    a.resize(n, std::hint::black_box(v));
    a
}

/// Store N pixels' results at k..k + N of `out`, those flagged in `saturated` (the same N
/// pixels) as saturated.
fn store<const N: usize>(
    out: &mut OutputSlices,
    k: usize,
    r: &mut PixelResults<N>,
    saturated: Option<&[bool]>,
) {
    if let Some(s) = saturated {
        for l in (0..N).filter(|&l| s[l]) {
            r.set(l, PixelEstimate::invalid(Validity::Saturated));
        }
    }
    let to = k..k + N;
    out.path_m[to.clone()].copy_from_slice(&r.path_m);
    out.amplitude[to.clone()].copy_from_slice(&r.amplitude);
    out.offset[to.clone()].copy_from_slice(&r.offset);
    out.crlb_m[to.clone()].copy_from_slice(&r.crlb_m);
    out.validity[to].copy_from_slice(&r.validity);
}

/// How many of pixels p..p + n the mask leaves out ([`NOT_NEEDED`] sigma).
#[inline]
fn not_needed(sigma: &Sigma, p: usize, n: usize) -> usize {
    match *sigma {
        Sigma::PerPixel(v) => v[p..p + n].iter().filter(|&&s| s == NOT_NEEDED).count(),
        _ => 0,
    }
}

/// Lanes' sigmas with the masked ones replaced by 1 (estimated, then overwritten), so the
/// kernels see only finite noise levels.
#[inline]
fn sanitised(s: &mut [f64], masked: usize) -> &[f64] {
    if masked > 0 {
        for v in s.iter_mut().filter(|v| **v == NOT_NEEDED) {
            *v = 1.0;
        }
    }
    s
}

/// Pixels k..k + n, all left out by the mask: not estimated.
fn skip(out: &mut OutputSlices, k: usize, n: usize) {
    for j in k..k + n {
        write(out, j, PixelEstimate::invalid(Validity::NotNeeded));
    }
}

/// The masked pixels of k..k + n (pixels p..) marked not needed after their block ran.
fn unneeded(out: &mut OutputSlices, k: usize, sigma: &Sigma, p: usize, n: usize) {
    for j in 0..n {
        if sigma.at(p + j) == Some(NOT_NEEDED) {
            write(out, k + j, PixelEstimate::invalid(Validity::NotNeeded));
        }
    }
}

/// Store pixel k's estimate: path and bound NaN unless valid.
#[inline(always)]
fn write(out: &mut OutputSlices, k: usize, est: PixelEstimate) {
    (
        out.path_m[k],
        out.amplitude[k],
        out.offset[k],
        out.crlb_m[k],
        out.validity[k],
    ) = est.stored();
}

/// Mutable views of the outputs for a range of pixels.
pub struct OutputSlices<'a> {
    pub path_m: &'a mut [f64],
    pub amplitude: &'a mut [f64],
    pub offset: &'a mut [f64],
    pub crlb_m: &'a mut [f64],
    pub validity: &'a mut [u8],
}

/// Per-thread scratch for one estimator: the samples of [`LANES`] pixels, its work space
/// and the lanes' results. Aligned to 128 bytes, like the lines its buffers live on, so
/// the scratch of two threads (often adjacent in one `Vec`) never shares a cache line.
#[derive(Debug, Clone)]
#[repr(align(128))]
pub struct Scratch {
    samples: Lines,
    /// A vector block's samples, pixel-major, for the distant-hypothesis test.
    block: Lines,
    work: Lines,
    lanes: LaneResults,
    wide: WideResults,
}

impl Scratch {
    /// Scratch sized for `estimator`.
    pub fn new(estimator: &Estimator) -> Scratch {
        Scratch {
            samples: Lines::new(estimator.delays() * LANES),
            block: Lines::new(2 * estimator.delays() * WIDE.max(LANES)),
            work: Lines::new(estimator.scratch_len()),
            lanes: LaneResults::default(),
            wide: WideResults::default(),
        }
    }
}

/// f64 storage in whole 128-byte lines (two cache lines, the unit the adjacent-line
/// prefetcher fetches), so the scratch of two threads never shares one: written every
/// few pixels, a shared line would bounce between the cores.
#[derive(Debug, Clone)]
struct Lines(Vec<Line>);

#[derive(Debug, Clone, Copy)]
#[repr(C, align(128))]
struct Line([f64; 16]);

impl Lines {
    fn new(n: usize) -> Lines {
        Lines(vec![Line([0.0; 16]); n.div_ceil(16).max(1)])
    }

    fn as_mut(&mut self) -> &mut [f64] {
        let n = self.0.len() * 16;
        // SAFETY: `Line` is 16 f64 with no padding (repr(C), 128 bytes, align 128), so the
        // lines are n contiguous f64, borrowed mutably through `self`.
        unsafe { std::slice::from_raw_parts_mut(self.0.as_mut_ptr().cast::<f64>(), n) }
    }
}

impl Estimator {
    /// Number of delays M the estimator expects.
    pub fn delays(&self) -> usize {
        match self {
            Estimator::Ml(p) => p.delays(),
            Estimator::Paper(p) => p.delays(),
        }
    }

    /// Length of the work space [`Estimator::estimate`] needs.
    pub fn scratch_len(&self) -> usize {
        match self {
            Estimator::Ml(p) => p.scratch_len(),
            Estimator::Paper(p) => p.delays(),
        }
    }

    /// Estimate one pixel from its M samples.
    pub fn estimate(&self, m: &[f64], sigma: Option<f64>, work: &mut [f64]) -> PixelEstimate {
        match self {
            Estimator::Ml(p) => p.estimate(m, sigma, work),
            Estimator::Paper(p) => p.estimate(m, sigma),
        }
    }

    /// Estimate pixels `first..first + out.len()` of a sweep with `pixels` per plane.
    /// `saturated`, if given, flags pixels with a saturated sample (per pixel, whole frame).
    #[allow(clippy::too_many_arguments)]
    pub fn estimate_pixels(
        &self,
        sweep: Samples,
        pixels: usize,
        first: usize,
        saturated: Option<&[bool]>,
        sigma: Sigma,
        scratch: &mut Scratch,
        mut out: OutputSlices,
    ) {
        let m = self.delays();
        let n = out.path_m.len();
        assert!(sweep.len() >= m * pixels && first + n <= pixels);
        if let Sigma::PerPixel(v) = sigma {
            assert_eq!(v.len(), pixels, "one sigma per pixel");
        }
        let mut k = 0;
        // `ml` takes LANES pixels at a time: their samples lane-major, each plane's run of
        // LANES pixels read (and converted) together.
        if let Estimator::Ml(plan) = self {
            // Single-precision planes on an AVX-512 machine: WIDE pixels at a time, read
            // from the planes in place.
            if let (Samples::F32(v), true) = (sweep, plan.wide_in_vectors()) {
                while k + WIDE <= n {
                    let p = first + k;
                    let r = &mut scratch.wide;
                    let mut buf = [0.0; WIDE];
                    let masked = not_needed(&sigma, p, WIDE);
                    if masked == WIDE {
                        skip(&mut out, k, WIDE);
                        k += WIDE;
                        continue;
                    }
                    let s = sigma.lanes(p, &mut buf).map(|s| sanitised(s, masked));
                    plan.estimate_wide(v, pixels, p, s, scratch.work.as_mut(), r);
                    store(&mut out, k, r, saturated.map(|s| &s[p..p + WIDE]));
                    distant(plan, sweep, pixels, p, k, WIDE, &sigma, scratch, &mut out);
                    if masked > 0 {
                        unneeded(&mut out, k, &sigma, p, WIDE);
                    }
                    k += WIDE;
                }
            }
            while k + LANES <= n {
                let p = first + k;
                let masked = not_needed(&sigma, p, LANES);
                if masked == LANES {
                    skip(&mut out, k, LANES);
                    k += LANES;
                    continue;
                }
                let samples = &mut scratch.samples.as_mut()[..m * LANES];
                match sweep {
                    Samples::F32(v) => gather_lanes_f32(v, pixels, p, samples),
                    Samples::F64(v) => {
                        for (i, s) in samples.chunks_exact_mut(LANES).enumerate() {
                            s.copy_from_slice(&v[i * pixels + p..i * pixels + p + LANES]);
                        }
                    }
                }
                let r = &mut scratch.lanes;
                let mut buf = [0.0; LANES];
                let s = sigma.lanes(p, &mut buf).map(|s| sanitised(s, masked));
                plan.estimate_lanes(samples, s, scratch.work.as_mut(), r);
                store(&mut out, k, r, saturated.map(|s| &s[p..p + LANES]));
                distant(plan, sweep, pixels, p, k, LANES, &sigma, scratch, &mut out);
                if masked > 0 {
                    unneeded(&mut out, k, &sigma, p, LANES);
                }
                k += LANES;
            }
        }
        for k in k..n {
            let p = first + k;
            let est = if sigma.at(p) == Some(NOT_NEEDED) {
                PixelEstimate::invalid(Validity::NotNeeded)
            } else if saturated.is_some_and(|s| s[p]) {
                PixelEstimate::invalid(Validity::Saturated)
            } else {
                // One strided gather per pixel; the match is outside the sample loop.
                let samples = &mut scratch.samples.as_mut()[..m];
                match sweep {
                    Samples::F32(v) => {
                        for (i, s) in samples.iter_mut().enumerate() {
                            *s = v[i * pixels + p] as f64;
                        }
                    }
                    Samples::F64(v) => {
                        for (i, s) in samples.iter_mut().enumerate() {
                            *s = v[i * pixels + p];
                        }
                    }
                }
                let s = sigma.at(p);
                self.estimate(&scratch.samples.as_mut()[..m], s, scratch.work.as_mut())
            };
            write(&mut out, k, est);
        }
    }

    /// Estimate a whole frame on up to `threads` threads (one scratch each).
    pub fn estimate_frame(
        &self,
        sweep: Samples,
        saturated: Option<&[bool]>,
        sigma: Sigma,
        scratch: &mut [Scratch],
        out: &mut DepthFrame,
    ) {
        let pixels = out.width * out.height;
        assert_eq!(sweep.len(), pixels * self.delays(), "sweep shape");
        let threads = scratch.len().max(1);
        if threads == 1 {
            // One thread: no spawn, so a frame allocates nothing.
            let out = out.slices();
            self.estimate_pixels(sweep, pixels, 0, saturated, sigma, &mut scratch[0], out);
            return;
        }
        // Blocks handed out one at a time to whichever thread is free: a core slowed by
        // other work (acquisition, another process, the hypervisor) then takes fewer
        // blocks instead of holding the frame up.
        let blocks = Mutex::new(
            out.path_m
                .chunks_mut(FRAME_BLOCK)
                .zip(out.amplitude.chunks_mut(FRAME_BLOCK))
                .zip(out.offset.chunks_mut(FRAME_BLOCK))
                .zip(out.crlb_m.chunks_mut(FRAME_BLOCK))
                .zip(out.validity.chunks_mut(FRAME_BLOCK))
                .enumerate(),
        );
        let work = |sc: &mut Scratch| loop {
            let next = blocks.lock().unwrap_or_else(PoisonError::into_inner).next();
            let Some((b, ((((path_m, amplitude), offset), crlb_m), validity))) = next else {
                break;
            };
            let out = OutputSlices {
                path_m,
                amplitude,
                offset,
                crlb_m,
                validity,
            };
            self.estimate_pixels(sweep, pixels, b * FRAME_BLOCK, saturated, sigma, sc, out);
        };
        let (mine, others) = scratch.split_first_mut().expect("one scratch at least");
        std::thread::scope(|s| {
            for sc in others {
                s.spawn(|| work(sc));
            }
            work(mine);
        });
    }
}

/// Pixels per block of a frame split over threads: a multiple of [`LANES`], 19 blocks
/// in a 640x240 frame.
pub const FRAME_BLOCK: usize = 8192;

mod distant;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::depth::ml::MlParams;
    use crate::depth::reference::ReferenceCurve;

    /// Minor page faults of the calling thread so far.
    fn minor_faults() -> i64 {
        let mut u = std::mem::MaybeUninit::<libc::rusage>::zeroed();
        // SAFETY: getrusage fills the struct it is given; RUSAGE_THREAD is Linux's.
        let r = unsafe { libc::getrusage(libc::RUSAGE_THREAD, u.as_mut_ptr()) };
        assert_eq!(r, 0);
        // SAFETY: initialised above (zeroed, then filled).
        unsafe { u.assume_init() }.ru_minflt
    }

    /// A frame's memory is mapped when the frame is made (a worker makes its frame when
    /// it plans ahead), not on the first estimate's writes: a 640x240 frame written whole
    /// right after it was made takes no page faults.
    #[test]
    fn a_new_frame_is_mapped_when_made_not_when_first_written() {
        let (w, h) = (640, 240);
        let mut f = DepthFrame::new(w, h);
        let before = minor_faults();
        f.path_m.fill(1.0);
        f.amplitude.fill(2.0);
        f.offset.fill(3.0);
        f.crlb_m.fill(4.0);
        f.validity.fill(Validity::Valid as u8);
        let faults = minor_faults() - before;
        std::hint::black_box(&f);
        // Four 1.2 MB arrays and one of 150 kB: some 1240 pages of 4 kB, had they been
        // left to the first write.
        assert!(faults < 20, "{faults} page faults writing a new frame");
        assert_eq!(f.valid_fraction(), 1.0);
    }

    /// Any split over threads and blocks, the lanes and the tail give what the per-pixel
    /// estimator gives, pixel by pixel, on a frame of an awkward size with bad pixels.
    #[test]
    fn frames_match_the_per_pixel_estimator_on_any_number_of_threads() {
        let c =
            ReferenceCurve::from_fn(-30e-9, 30e-9, 6001, |x| (-(x / 3e-9).powi(2)).exp()).unwrap();
        let delays: Vec<f64> = (0..16).map(|i| i as f64 * 0.6e-9).collect();
        let est = Estimator::Ml(MlPlan::new(&c, &delays, &MlParams::default()).unwrap());
        let (w, h) = (101, 83);
        let n = w * h;
        let mut rng = pptof_base::rng::Rng::new(9);
        let mut sweep = vec![0f32; 16 * n];
        let mut pixels = Vec::with_capacity(n);
        for p in 0..n {
            let tau = -2e-9 + 12e-9 * rng.uniform();
            let mut x: Vec<f64> = delays
                .iter()
                .map(|&s| 80.0 * c.eval(s - tau) + 4.0 + 0.3 * rng.normal())
                .collect();
            if p % 97 == 0 {
                x[p % 16] = f64::NAN;
            }
            if p % 89 == 0 {
                x.fill(2.0);
            }
            for (i, v) in x.iter().enumerate() {
                sweep[i * n + p] = *v as f32;
            }
            pixels.push(x.iter().map(|&v| v as f32 as f64).collect::<Vec<f64>>());
        }
        let saturated: Vec<bool> = (0..n).map(|p| p % 101 == 7).collect();
        let mut work = vec![0.0; est.scratch_len()];
        let one: Vec<PixelEstimate> = pixels
            .iter()
            .enumerate()
            .map(|(p, x)| {
                if saturated[p] {
                    PixelEstimate::invalid(Validity::Saturated)
                } else {
                    est.estimate(x, None, &mut work)
                }
            })
            .collect();
        for threads in [1, 2, 3] {
            let mut scratch: Vec<Scratch> = (0..threads).map(|_| Scratch::new(&est)).collect();
            let mut out = DepthFrame::new(w, h);
            est.estimate_frame(
                Samples::F32(&sweep),
                Some(&saturated),
                Sigma::Residual,
                &mut scratch,
                &mut out,
            );
            for (p, e) in one.iter().enumerate() {
                assert_eq!(
                    out.validity[p], e.validity as u8,
                    "{threads} threads, pixel {p}"
                );
                if e.validity.is_valid() {
                    assert!((out.path_m[p] - e.path_m).abs() < 1e-9, "pixel {p}");
                    let crlb = e.crlb_path_m.unwrap();
                    assert!((out.crlb_m[p] - crlb).abs() <= 1e-9 * crlb, "pixel {p}");
                } else {
                    assert!(out.path_m[p].is_nan() && out.crlb_m[p].is_nan());
                }
            }
            assert!(out.valid_fraction() > 0.6, "{}", out.valid_fraction());
        }
    }

    /// With the distant-hypothesis test on, the vector blocks' screen (taken from the
    /// planes for a block at a time) and the full test on the pixels it leaves give the
    /// per-pixel estimator's verdicts, pixel by pixel: over a lobed reference, 16 delays
    /// over 45 ns and gains over 25 dB, so most pixels pass on the screen (about three in
    /// four here), others on the full test and some are ambiguous; for float and double
    /// sweeps, with sigma known and not.
    #[test]
    fn the_block_screen_decides_as_the_per_pixel_test_does() {
        let c = ReferenceCurve::from_fn(-100e-9, 100e-9, 20001, |x| {
            (-(x / 28.4e-9).powi(2)).exp() * (std::f64::consts::TAU * x / 19.6e-9).cos()
        })
        .unwrap();
        let delays: Vec<f64> = (0..16).map(|i| i as f64 * 3e-9).collect();
        let params = MlParams {
            distant_false_alarm: Some(1e-6),
            distant_range_s: Some((-40e-9, 90e-9)),
            ..MlParams::default()
        };
        let est = Estimator::Ml(MlPlan::new(&c, &delays, &params).unwrap());
        let (w, h) = (67, 31);
        let n = w * h;
        let mut rng = pptof_base::rng::Rng::new(3);
        let mut sweep = vec![0f64; 16 * n];
        let mut pixels = Vec::with_capacity(n);
        let sigma: Vec<f64> = (0..n).map(|p| 0.5 + (p % 5) as f64 * 0.25).collect();
        for (p, s) in sigma.iter().enumerate() {
            let tau = -c.peak_lag() + 45e-9 * rng.uniform();
            let a = 10f64.powf(0.5 + 2.5 * rng.uniform());
            let x: Vec<f64> = delays
                .iter()
                .map(|&d| a * c.eval(d - tau) + 4.0 + s * rng.normal())
                .collect();
            for (i, v) in x.iter().enumerate() {
                sweep[i * n + p] = *v as f32 as f64;
            }
            pixels.push(x.iter().map(|&v| v as f32 as f64).collect::<Vec<f64>>());
        }
        let sweep32: Vec<f32> = sweep.iter().map(|&v| v as f32).collect();
        let mut work = vec![0.0; est.scratch_len()];
        for known in [true, false] {
            let one: Vec<PixelEstimate> = pixels
                .iter()
                .enumerate()
                .map(|(p, x)| est.estimate(x, known.then_some(sigma[p]), &mut work))
                .collect();
            let mut counts = [0usize; 256];
            for e in &one {
                counts[e.validity as usize] += 1;
            }
            assert!(counts[Validity::Valid as usize] > n / 5, "{counts:?}");
            assert!(counts[Validity::Ambiguous as usize] > n / 50, "{counts:?}");
            for samples in [Samples::F32(&sweep32), Samples::F64(&sweep)] {
                let mut scratch = vec![Scratch::new(&est), Scratch::new(&est)];
                let mut out = DepthFrame::new(w, h);
                let s = if known {
                    Sigma::PerPixel(&sigma)
                } else {
                    Sigma::Residual
                };
                est.estimate_frame(samples, None, s, &mut scratch, &mut out);
                for (p, e) in one.iter().enumerate() {
                    assert_eq!(
                        out.validity[p], e.validity as u8,
                        "known {known}, pixel {p}"
                    );
                    if e.validity.is_valid() {
                        assert!((out.path_m[p] - e.path_m).abs() < 1e-9, "pixel {p}");
                    }
                }
            }
        }
    }
}
