//! The sweep planner: the delays and the frames per delay that reach a stated depth
//! precision over a range of interest in the fewest raw frames (bench time: each raw frame
//! is one frame period of the camera).
//!
//! **The model.** A pixel's samples are m_j = a C(s_j - tau) + b + n_j with n_j of standard
//! deviation sigma (one frame's, from the sensor noise model) over sqrt(K) for K frames
//! averaged. The ML estimate's path error is Gaussian with the Cramér–Rao bound as its
//! standard deviation where the estimator is efficient (docs/depth.md: 99.7 % of valid
//! pixels within 3 bounds on the Boehler bench), and the bound factors as
//!
//! ```text
//!   sd_z(pixel i, tau) = c g(D, tau) (sigma_i / a_i) |dz/dpath|_i / sqrt(K)
//! ```
//!
//! where g(D, tau) is the bound of tau for the delay set D at a = sigma = 1, offset free
//! ([`crate::depth::crlb`]). So a scene (a population of pixels) enters only through the
//! factors h_i = c (sigma_i / a_i) |dz/dpath|_i, and the predicted quantile of |z error|
//! is q(D, K) = G(D) Q(h) / sqrt(K), where G(D) is the worst g over the taus of the range
//! and Q(h) the quantile of |N(0, h_i^2)| over the pixels: for `p99` the x with
//! mean_i P(|e_i| > x) = 0.01, for `median` 0.5, and for `max` the error the largest of
//! the pixels' errors stays within in a stated fraction c of frames (the confidence,
//! default 0.9), sum_i ln(1 - P(|e_i| > x)) = ln c.
//!
//! **The search.** For each M from [`MIN_DELAYS`] to the limit, a coordinate descent on
//! the delayer's grid (a 50 ps scan, then 10 ps) minimises G(D) with the delays at least
//! the minimum spacing apart, from a uniform start and a few seeded random ones; K is the
//! fewest frames that bring q to the target, and the plan of fewest raw frames M K wins
//! (fewer delays on a tie). A set whose bound is singular somewhere in the range (tau not
//! identifiable) is never chosen.
//!
//! **The distant-hypothesis test** ([`lobes`]): with [`Problem::rivals`] the plan's pixels
//! must also pass the estimator's test against other lobes, at least a stated share of them
//! predicted; a precision set that does not reach it at its frames is searched again over
//! the delayer's whole range.

use crate::depth::crlb::crlb_tau;
use crate::depth::detection::normal_tail;
use crate::depth::estimate::Offset;
use crate::depth::placement::Placement;
use crate::depth::reference::ReferenceCurve;
use crate::device::delay::{DelayPs, DEFAULT_MAX_PS, GRID_PS as STEP_PS};
use lobes::{Goal, LobeTable, Rivals};
use pptof_base::units::SPEED_OF_LIGHT;

/// Most pixels a population weighs: a regular sample of a larger frame, each standing for
/// its share.
pub const MAX_SAMPLES: usize = 20_000;

/// The fewest delays a plan has: three unknowns (a, b, tau) and one more, as the daemon
/// requires of any sweep.
pub const MIN_DELAYS: usize = 4;

/// The share of frames whose worst pixel a `max` plan keeps within its target, unless
/// stated.
pub const DEFAULT_CONFIDENCE: f64 = 0.9;

/// Which statistic of the scene's |z error| the target bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Quantile {
    /// The largest error over the scene's pixels, met by a fraction `confidence` of frames
    /// (0 < confidence < 1; 0.5 is the median of a frame's worst error).
    Max {
        confidence: f64,
    },
    P99,
    Median,
}

impl Quantile {
    /// The largest error, met by [`DEFAULT_CONFIDENCE`] of frames.
    pub const MAX: Quantile = Quantile::Max {
        confidence: DEFAULT_CONFIDENCE,
    };

    pub fn name(self) -> &'static str {
        match self {
            Quantile::Max { .. } => "max",
            Quantile::P99 => "p99",
            Quantile::Median => "median",
        }
    }

    /// The share of frames the target holds for: `max`'s confidence; p99 and median are
    /// statistics over the pixels of each frame and have none (`None`).
    pub fn confidence(self) -> Option<f64> {
        match self {
            Quantile::Max { confidence } => Some(confidence),
            _ => None,
        }
    }

    /// A confidence is a probability strictly between 0 and 1.
    pub fn valid_confidence(c: f64) -> bool {
        c.is_finite() && 0.0 < c && c < 1.0
    }
}

/// The pixels a plan must serve: each one's factor h_i = c (sigma_i / a_i) |dz/dpath|_i,
/// metres of z error per unit of the bound g (one frame).
#[derive(Debug, Clone, PartialEq)]
pub struct Population {
    factors: Vec<f64>,
    /// One frame's amplitude-to-noise ratio a_i / sigma_i of each pixel (the
    /// distant-hypothesis test's brightness, [`lobes`]).
    snr: Vec<f64>,
    /// Pixels each factor stands for (a sample of a larger frame).
    weight: f64,
}

/// Why no plan was made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PlanError {
    #[error(
        "no pixel of the scene can be planned for: none has light and a finite noise in the range"
    )]
    EmptyPopulation,
    #[error("the delay window {lo_ns:.2}-{hi_ns:.2} ns holds fewer than {MIN_DELAYS} delays {spacing_ns:.2} ns apart")]
    WindowTooNarrow {
        lo_ns: f64,
        hi_ns: f64,
        spacing_ns: f64,
    },
    #[error("the target of {target_mm} mm needs more than {max_frames} frames per delay with at most {max_delays} delays (best: {best_mm:.2} mm at {max_frames} frames)")]
    Unreachable {
        target_mm: f64,
        max_frames: usize,
        max_delays: usize,
        best_mm: f64,
    },
    #[error("{0}")]
    Input(String),
}

impl Population {
    /// From each pixel's amplitude a (the reference's units per DN of A - B), one frame's
    /// noise sigma (DN) and |dz/dpath|; pixels with a non-finite or non-positive factor
    /// (no light, no amplitude) are left out. `weight`: pixels each entry stands for.
    pub fn new(amplitude: &[f64], sigma: &[f64], dz_dpath: &[f64], weight: f64) -> Population {
        let (factors, snr) = amplitude
            .iter()
            .zip(sigma)
            .zip(dz_dpath)
            .map(|((&a, &s), &dz)| (SPEED_OF_LIGHT * s * dz.abs() / a, a / s))
            .filter(|(h, _)| h.is_finite() && *h > 0.0)
            .unzip();
        Population {
            factors,
            snr,
            weight: weight.max(1.0),
        }
    }

    /// Pixels planned for (entries times weight).
    pub fn pixels(&self) -> f64 {
        self.factors.len() as f64 * self.weight
    }

    pub fn is_empty(&self) -> bool {
        self.factors.is_empty()
    }

    /// Q(h): the quantile `q` of |z error| over the pixels at unit bound and one frame.
    pub fn quantile_factor(&self, q: Quantile) -> f64 {
        if self.factors.is_empty() {
            return f64::NAN;
        }
        let n = self.pixels();
        let w = self.weight;
        let hmax = self.factors.iter().copied().fold(0.0, f64::max);
        // P(|e| > x) for N(0, h^2): 2 Q(x / h).
        let exceed = |x: f64, h: f64| (2.0 * normal_tail(x / h)).min(1.0);
        let excess = |x: f64| -> f64 {
            match q {
                Quantile::Max { confidence } => {
                    self.factors
                        .iter()
                        .map(|&h| w * (-exceed(x, h)).ln_1p())
                        .sum::<f64>()
                        - confidence.ln()
                }
                Quantile::P99 => {
                    self.factors.iter().map(|&h| w * exceed(x, h)).sum::<f64>() - 0.01 * n
                }
                Quantile::Median => {
                    self.factors.iter().map(|&h| w * exceed(x, h)).sum::<f64>() - 0.5 * n
                }
            }
        };
        // Max: the excess rises from -inf to -ln c > 0 as x grows; the others fall.
        let (mut lo, mut hi) = (0.0, hmax * 40.0);
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            let e = excess(mid);
            let above = match q {
                Quantile::Max { .. } => e < 0.0,
                _ => e > 0.0,
            };
            if above {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }
}

/// The planner's limits.
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    /// Fewest delays in a sweep (at least [`MIN_DELAYS`]).
    pub min_delays: usize,
    /// Most delays in a sweep.
    pub max_delays: usize,
    /// Most frames per delay.
    pub max_frames_per_delay: usize,
    /// The window the delays may take, ps (the delayer's 0-50 ns, narrowed to the range).
    pub window_ps: (u32, u32),
    /// Least distance between two delays, ps.
    pub min_spacing_ps: u32,
}

/// The predicted |z error| of a sweep over the range, m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    pub median_m: f64,
    pub p99_m: f64,
    pub max_m: f64,
}

impl Prediction {
    pub fn get(&self, q: Quantile) -> f64 {
        match q {
            Quantile::Max { .. } => self.max_m,
            Quantile::P99 => self.p99_m,
            Quantile::Median => self.median_m,
        }
    }
}

/// A planned sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    pub delays: Vec<DelayPs>,
    pub frames_per_delay: usize,
    pub predicted: Prediction,
    /// With a distant-hypothesis test to pass ([`Problem::rivals`]): the predicted share
    /// of the planned pixels it keeps and the closest rival's correlation.
    pub lobes: Option<LobesPredicted>,
}

/// What a plan predicts of the distant-hypothesis test ([`lobes`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LobesPredicted {
    /// The share of the planned pixels the test keeps.
    pub kept_share: f64,
    /// The largest correlation of a target's template with a rival's over the range.
    pub closest_rival: f64,
}

impl Plan {
    pub fn raw_frames(&self) -> usize {
        self.delays.len() * self.frames_per_delay
    }
}

/// The scene and the range a plan is for, with the reference it is estimated against.
pub struct Problem<'a> {
    pub reference: &'a ReferenceCurve,
    pub population: &'a Population,
    /// Delays tau (s) of the paths the range of interest holds, sampled densely enough
    /// that the bound between two of them is no worse (a few dozen over a lobe).
    pub taus: Vec<f64>,
    /// The distant-hypothesis test the plan's pixels must pass, if the estimator runs it.
    pub rivals: Option<Rivals>,
}

impl Problem<'_> {
    /// The same problem with a distant-hypothesis test its pixels must pass (or none).
    pub fn with_rivals(self, rivals: Option<Rivals>) -> Self {
        Problem { rivals, ..self }
    }

    /// The taus of paths `path_lo..=path_hi` (m, d_o included), `n` of them.
    pub fn taus_of_paths(path_lo: f64, path_hi: f64, n: usize) -> Vec<f64> {
        let n = n.max(2);
        (0..n)
            .map(|k| (path_lo + (path_hi - path_lo) * k as f64 / (n - 1) as f64) / SPEED_OF_LIGHT)
            .collect()
    }

    /// G(D): the worst bound of tau over the range at a = sigma = 1 (s); infinite where
    /// tau is not identifiable.
    pub fn worst_bound(&self, delays_s: &[f64]) -> f64 {
        let mut worst = 0.0f64;
        for &t in &self.taus {
            match crlb_tau(self.reference, delays_s, t, 1.0, 1.0, Offset::Free) {
                Some(g) if g.is_finite() => worst = worst.max(g),
                _ => return f64::INFINITY,
            }
        }
        worst
    }

    /// The predicted errors of `delays` with `frames` frames per delay, the max one met by
    /// a fraction `confidence` of frames.
    pub fn predict(&self, delays: &[DelayPs], frames: usize, confidence: f64) -> Prediction {
        let ds: Vec<f64> = delays.iter().map(|d| d.seconds()).collect();
        let g = self.worst_bound(&ds) / (frames.max(1) as f64).sqrt();
        Prediction {
            median_m: g * self.population.quantile_factor(Quantile::Median),
            p99_m: g * self.population.quantile_factor(Quantile::P99),
            max_m: g * self
                .population
                .quantile_factor(Quantile::Max { confidence }),
        }
    }

    /// The fewest frames per delay that bring the `q` error of a set of worst bound `g`
    /// to `target_m`; `None` beyond `max_frames`.
    pub fn frames_for(&self, g: f64, qf: f64, target_m: f64, max_frames: usize) -> Option<usize> {
        let k = (g * qf / target_m).powi(2).ceil();
        (k.is_finite() && k <= max_frames as f64).then(|| (k as usize).max(1))
    }

    /// The plan of fewest raw frames whose predicted `q` error is at most `target_m`.
    pub fn plan(&self, target_m: f64, q: Quantile, limits: &Limits) -> Result<Plan, PlanError> {
        if !(target_m.is_finite() && target_m > 0.0) {
            return Err(PlanError::Input(format!(
                "target {target_m} m: allowed: a positive precision"
            )));
        }
        if self.population.is_empty() {
            return Err(PlanError::EmptyPopulation);
        }
        let confidence = match q.confidence() {
            Some(c) if !Quantile::valid_confidence(c) => {
                return Err(PlanError::Input(format!(
                    "confidence {c}: allowed: a share of frames above 0 and below 1"
                )))
            }
            c => c.unwrap_or(DEFAULT_CONFIDENCE),
        };
        let qf = self.population.quantile_factor(q);
        let (lo, hi) = limits.window_ps;
        let spacing = limits.min_spacing_ps.max(STEP_PS);
        let room = hi.saturating_sub(lo) / spacing + 1;
        if (room as usize) < MIN_DELAYS {
            return Err(PlanError::WindowTooNarrow {
                lo_ns: lo as f64 * 1e-3,
                hi_ns: hi as f64 * 1e-3,
                spacing_ns: spacing as f64 * 1e-3,
            });
        }
        let top = limits.max_delays.max(MIN_DELAYS).min(room as usize);
        let bottom = limits.min_delays.max(MIN_DELAYS).min(top);
        let lobes = self.rivals.as_ref().and_then(|r| {
            let targets: Vec<f64> = (0..9)
                .map(|q| self.taus[q * (self.taus.len() - 1) / 8])
                .collect();
            LobeTable::new(self.reference, &targets, r).map(|t| (t, *r))
        });
        let mut best: Option<Plan> = None;
        let mut best_error = f64::INFINITY;
        for m in bottom..=top {
            // A plan of m delays costs at least m raw frames: once the best costs no more,
            // more delays cannot beat it.
            if best.as_ref().is_some_and(|b| b.raw_frames() <= m) {
                break;
            }
            let set = self.optimise(m, (lo, hi), spacing);
            let ds: Vec<f64> = set.iter().map(|d| d.seconds()).collect();
            let g = self.worst_bound(&ds);
            best_error = best_error.min(g * qf / (limits.max_frames_per_delay as f64).sqrt());
            let own = self.frames_for(g, qf, target_m, limits.max_frames_per_delay);
            let found = match &lobes {
                None => own.map(|k| (set, k)),
                Some((table, rivals)) => {
                    let goal = Goal {
                        qf,
                        target_m,
                        max_frames: limits.max_frames_per_delay,
                        spacing,
                    };
                    self.separated((set, own), &goal, table, rivals)
                }
            };
            let Some((set, k)) = found else {
                continue;
            };
            if best.as_ref().is_none_or(|b| m * k < b.raw_frames()) {
                let lobes = lobes.as_ref().map(|(table, _)| {
                    let ps: Vec<u32> = set.iter().map(|d| d.0).collect();
                    let sep = table.separation(&ps);
                    LobesPredicted {
                        kept_share: self.population.kept_share(&sep, k, table.z()),
                        closest_rival: sep.closest,
                    }
                });
                best = Some(Plan {
                    predicted: self.predict(&set, k, confidence),
                    delays: set,
                    frames_per_delay: k,
                    lobes,
                });
            }
        }
        best.ok_or(PlanError::Unreachable {
            target_mm: target_m * 1e3,
            max_frames: limits.max_frames_per_delay,
            max_delays: top,
            best_mm: best_error * 1e3,
        })
    }

    /// `m` delays in `lo..=hi` ps, at least `spacing` apart, that minimise G.
    pub fn optimise(&self, m: usize, (lo, hi): (u32, u32), spacing: u32) -> Vec<DelayPs> {
        let uniform: Vec<u32> = (0..m)
            .map(|j| snap(lo + ((hi - lo) as f64 * j as f64 / (m - 1) as f64) as u32))
            .collect();
        let mut starts = vec![uniform];
        let mut rng = 0x9E37_79B9_7F4A_7C15u64 ^ m as u64;
        for _ in 0..3 {
            let mut s: Vec<u32> = (0..m)
                .map(|_| {
                    rng = rng
                        .wrapping_mul(6_364_136_223_846_793_005)
                        .wrapping_add(1_442_695_040_888_963_407);
                    snap(lo + ((rng >> 33) % (hi - lo + 1) as u64) as u32)
                })
                .collect();
            s.sort_unstable();
            if spread(&mut s, (lo, hi), spacing) {
                starts.push(s);
            }
        }
        let mut best = (f64::INFINITY, Vec::new());
        for s in starts {
            let (g, set) = self.descend(s, (lo, hi), spacing);
            if g < best.0 {
                best = (g, set);
            }
        }
        best.1.into_iter().map(DelayPs).collect()
    }

    /// Coordinate descent from `set` (sorted, spaced): each delay moved to its best place
    /// between its neighbours, at 50 ps and then 10 ps, until nothing improves.
    fn descend(&self, set: Vec<u32>, window: (u32, u32), spacing: u32) -> (f64, Vec<u32>) {
        let eval = |s: &[u32]| {
            let ds: Vec<f64> = s.iter().map(|&p| p as f64 * 1e-12).collect();
            self.worst_bound(&ds)
        };
        descend_by(
            set,
            window,
            spacing,
            &[(50, None), (STEP_PS, Some(50))],
            eval,
        )
    }
}

/// Coordinate descent from `set` (sorted, spaced) on `eval`: for each `(step, reach)` in
/// turn, each delay moved to its best place between its neighbours (within `reach` of
/// where it is, if given) on a grid of `step` ps, until nothing improves. Returns the
/// value and the set.
fn descend_by(
    mut set: Vec<u32>,
    (lo, hi): (u32, u32),
    spacing: u32,
    steps: &[(u32, Option<u32>)],
    eval: impl Fn(&[u32]) -> f64,
) -> (f64, Vec<u32>) {
    let mut g = eval(&set);
    for &(step, reach) in steps {
        for _round in 0..40 {
            let mut moved = false;
            for j in 0..set.len() {
                let left = if j == 0 { lo } else { set[j - 1] + spacing };
                let right = if j + 1 == set.len() {
                    hi
                } else {
                    set[j + 1].saturating_sub(spacing)
                };
                if left > right {
                    continue;
                }
                let (from, to) = match reach {
                    Some(r) => (set[j].saturating_sub(r).max(left), (set[j] + r).min(right)),
                    None => (left, right),
                };
                let keep = set[j];
                let mut best = (g, keep);
                let mut p = snap_up(from);
                while p <= to {
                    set[j] = p;
                    let v = eval(&set);
                    if v < best.0 * (1.0 - 1e-9) {
                        best = (v, p);
                    }
                    p += step;
                }
                set[j] = best.1;
                if best.1 != keep {
                    g = best.0;
                    moved = true;
                }
            }
            if !moved {
                break;
            }
        }
    }
    (g, set)
}

impl Problem<'_> {
    /// A uniform set of `m` delays over the window (the comparison of equal cost).
    pub fn uniform(m: usize, (lo, hi): (u32, u32)) -> Vec<DelayPs> {
        (0..m)
            .map(|j| {
                DelayPs(snap(
                    lo + ((hi - lo) as f64 * j as f64 / (m.max(2) - 1) as f64) as u32,
                ))
            })
            .collect()
    }
}

/// |dz/dpath| of pixel `i` at z-depth `z` along its ray (a central difference of the
/// bistatic geometry, eqs. 20-22).
pub fn dz_dpath(placement: &Placement, i: usize, z: f64) -> f64 {
    let h = 1e-4;
    let slope = (placement.path_at_depth(i, z + h) - placement.path_at_depth(i, z - h)) / (2.0 * h);
    1.0 / slope
}

/// The least and the largest total path (m) of `pixels`' rays at z-depths in
/// `near..=far`.
pub fn path_span(
    placement: &Placement,
    pixels: impl Iterator<Item = usize>,
    (near, far): (f64, f64),
) -> (f64, f64) {
    pixels.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), i| {
        (
            lo.min(placement.path_at_depth(i, near)),
            hi.max(placement.path_at_depth(i, far)),
        )
    })
}

/// The delays (ps, on the grid, within the delayer's 0-50 ns) that can see paths
/// `lo..=hi` (m): each path's peak +- one main-lobe width of `reference`.
pub fn window_of_paths(reference: &ReferenceCurve, (lo, hi): (f64, f64)) -> (u32, u32) {
    let (peak, lobe) = (reference.peak_lag(), reference.main_lobe_width());
    let to_ps = |s: f64| (s * 1e12).clamp(0.0, DEFAULT_MAX_PS as f64) as u32 / STEP_PS * STEP_PS;
    (
        to_ps(lo / SPEED_OF_LIGHT + peak - lobe),
        to_ps(hi / SPEED_OF_LIGHT + peak + lobe),
    )
}

/// `p` down to the delayer's grid.
fn snap(p: u32) -> u32 {
    p / STEP_PS * STEP_PS
}

/// `p` up to the delayer's grid.
fn snap_up(p: u32) -> u32 {
    p.div_ceil(STEP_PS) * STEP_PS
}

/// Push a sorted set apart to `spacing` within the window; false if it cannot be.
fn spread(s: &mut [u32], (lo, hi): (u32, u32), spacing: u32) -> bool {
    for j in 0..s.len() {
        let least = if j == 0 { lo } else { s[j - 1] + spacing };
        s[j] = s[j].max(least);
    }
    for j in (0..s.len()).rev() {
        let most = if j + 1 == s.len() {
            hi
        } else {
            s[j + 1].saturating_sub(spacing)
        };
        s[j] = s[j].min(most);
    }
    s.windows(2).all(|w| w[1] >= w[0] + spacing) && s.first().is_some_and(|&f| f >= lo)
}

pub mod exposure;
pub mod lobes;
pub mod measured;

#[cfg(test)]
mod tests;
