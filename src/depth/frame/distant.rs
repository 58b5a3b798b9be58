//! The distant-hypothesis test and the multipath bound on a vector block's valid pixels,
//! after the vector kernels estimated them (the per-pixel estimator runs both itself).
//!
//! **Why a block.** Most valid pixels pass the test's screen ([`MlPlan::distant_screened`])
//! and need nothing else; the screen's three sums (the mean, the centred energy and the
//! correlation with the pixel's template) are taken here for the block's pixels at once,
//! lane by lane from the sweep's planes, so a screened pixel costs a few vector operations
//! instead of a gather of its samples and a scalar pass over them. Only the pixels the
//! screen leaves (and, with the multipath bound on, every valid one) get their samples
//! pixel-major for [`MlPlan::distant_check`].

use super::{write, OutputSlices, Samples, Scratch};
use crate::depth::estimate::{Offset, PixelEstimate, Validity};
use crate::depth::inputs::Sigma;
use crate::depth::ml::{MlPlan, MultipathOutcome, WIDE};

/// [`MlPlan::distant_check`] and [`MlPlan::multipath_bound`] on the valid ones of pixels
/// p..p + n (n <= [`WIDE`]) of a sweep of `pixels` pixels a plane, stored at k..k + n of
/// `out` by the vector kernels.
#[allow(clippy::too_many_arguments)]
pub(super) fn distant(
    plan: &MlPlan,
    sweep: Samples,
    pixels: usize,
    p: usize,
    k: usize,
    n: usize,
    sigma: &Sigma,
    scratch: &mut Scratch,
    out: &mut OutputSlices,
) {
    if plan.distant_scratch_len() == 0 && !plan.has_multipath_bound() {
        return;
    }
    let m = plan.delays();
    let mut todo = [false; WIDE];
    let todo = &mut todo[..n];
    for (j, t) in todo.iter_mut().enumerate() {
        *t = out.validity[k + j] == Validity::Valid as u8;
    }
    if !todo.contains(&true) {
        return;
    }
    // The block's samples plane-major, WIDE lanes a delay (zeros past n), then room for
    // the templates, lane by lane, and afterwards for the pixel-major samples.
    let (planes, rest) = scratch.block.as_mut()[..2 * m * WIDE].split_at_mut(m * WIDE);
    for (i, lanes) in planes.chunks_exact_mut(WIDE).enumerate() {
        let at = i * pixels + p;
        match sweep {
            Samples::F32(v) => {
                for (x, &y) in lanes.iter_mut().zip(&v[at..at + n]) {
                    *x = y as f64;
                }
            }
            Samples::F64(v) => lanes[..n].copy_from_slice(&v[at..at + n]),
        }
        lanes[n..].fill(0.0);
    }
    if !plan.has_multipath_bound() {
        screen(plan, planes, rest, sigma, p, &out.path_m[k..k + n], todo);
    }
    for (j, row) in rest.chunks_exact_mut(m).take(n).enumerate() {
        if todo[j] {
            for (i, x) in row.iter_mut().enumerate() {
                *x = planes[i * WIDE + j];
            }
        }
    }
    // The multipath bound's outcomes (bounded, resolved), counted once for the block.
    let mut tally = [0; 2];
    for j in (0..n).filter(|&j| todo[j]) {
        let samples = &rest[j * m..(j + 1) * m];
        let est = PixelEstimate {
            path_m: out.path_m[k + j],
            amplitude: out.amplitude[k + j],
            offset: out.offset[k + j],
            crlb_path_m: Some(out.crlb_m[k + j]).filter(|c| c.is_finite()),
            validity: Validity::Valid,
        };
        let work = scratch.work.as_mut();
        let at = work.len() - plan.distant_scratch_len();
        let mut checked = plan.distant_check(samples, sigma.at(p + j), est, &mut work[at..]);
        if !checked.validity.is_valid() {
            out.validity[k + j] = checked.validity as u8;
            out.path_m[k + j] = f64::NAN;
            out.crlb_m[k + j] = f64::NAN;
        } else {
            let outcome = plan.multipath_bound_uncounted(samples, sigma.at(p + j), &mut checked);
            match outcome {
                MultipathOutcome::None => {}
                MultipathOutcome::Uninformative => write(out, k + j, checked),
                MultipathOutcome::Bounded | MultipathOutcome::Resolved => {
                    out.crlb_m[k + j] = checked.crlb_path_m.unwrap_or(f64::NAN);
                    tally[(outcome == MultipathOutcome::Resolved) as usize] += 1;
                }
            }
        }
    }
    plan.count_multipath(tally[0], tally[1]);
}

/// Clear `todo` for the block's pixels (pixel p on, their paths `path_m`) that the
/// screen passes, from the plane-major samples `planes` ([`WIDE`] lanes a delay);
/// `templates` (as long) is scratch for their templates, lane by lane.
fn screen(
    plan: &MlPlan,
    planes: &[f64],
    templates: &mut [f64],
    sigma: &Sigma,
    p: usize,
    path_m: &[f64],
    todo: &mut [bool],
) {
    let n = todo.len();
    let mut fine = [0usize; WIDE];
    templates.fill(0.0);
    for j in 0..n {
        match plan.distant_row(path_m[j]) {
            Some((at, row)) if todo[j] => {
                fine[j] = at;
                for (i, &c) in row.iter().enumerate() {
                    templates[i * WIDE + j] = c;
                }
            }
            _ => todo[j] = false,
        }
    }
    let free = plan.offset() == Offset::Free;
    #[cfg(target_arch = "x86_64")]
    let (g_in, energy) = if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU reports AVX2.
        unsafe { sums_avx2(planes, templates, free) }
    } else {
        sums(planes, templates, free)
    };
    #[cfg(not(target_arch = "x86_64"))]
    let (g_in, energy) = sums(planes, templates, free);
    for (j, t) in todo.iter_mut().enumerate() {
        if *t && plan.distant_screened(fine[j], g_in[j], energy[j], sigma.at(p + j)) {
            *t = false;
        }
    }
}

/// Per lane, <m - mu, c> and |m - mu|^2 over the delays (mu the lane's mean if `free`,
/// else 0) for the plane-major samples and templates, [`WIDE`] lanes a delay: the sums of
/// [`MlPlan::distant_check`], in its order.
#[inline(always)]
fn sums(planes: &[f64], templates: &[f64], free: bool) -> ([f64; WIDE], [f64; WIDE]) {
    let lanes = |v: &[f64]| -> [f64; WIDE] { v.try_into().expect("WIDE lanes") };
    let mut mu = [0.0; WIDE];
    if free {
        let mut count = 0.0;
        for x in planes.chunks_exact(WIDE).map(lanes) {
            for l in 0..WIDE {
                mu[l] += x[l];
            }
            count += 1.0;
        }
        for v in &mut mu {
            *v /= count;
        }
    }
    let (mut g, mut e) = ([0.0; WIDE], [0.0; WIDE]);
    for (x, c) in planes
        .chunks_exact(WIDE)
        .map(lanes)
        .zip(templates.chunks_exact(WIDE).map(lanes))
    {
        for l in 0..WIDE {
            let d = x[l] - mu[l];
            g[l] += d * c[l];
            e[l] += d * d;
        }
    }
    (g, e)
}

/// [`sums`] four lanes an instruction. AVX2 without FMA: a fused multiply-add would round
/// differently from [`MlPlan::distant_check`]'s own sums, and the screen is to decide as it
/// does.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sums_avx2(planes: &[f64], templates: &[f64], free: bool) -> ([f64; WIDE], [f64; WIDE]) {
    sums(planes, templates, free)
}
