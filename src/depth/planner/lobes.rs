//! Plans the distant-hypothesis test can pass: delays that tell the target's main lobe from
//! every other lobe the scene's surfaces can put in the window.
//!
//! **Why.** The estimator keeps a pixel only when its fit beats every rival delay of
//! another lobe by z noise units (`depth::ml::distant`, Q(z) the test's false-alarm rate).
//! A target of amplitude A (noise units of its template's norm) whose template correlates
//! rho with the likest rival passes once A^2 (1 - rho^2) > z^2. A set planned for precision
//! alone puts every delay on the target's main lobe; over so narrow a window a side lobe 20
//! ns away has the main lobe's shape (rho 0.9998 on the 1 m room), and no realistic SNR
//! passes: measured, 43 of 55,582 target pixels valid.
//!
//! **The separation.** For a delay set D let n(tau) be the norm of the centred template
//! u~(tau) at unit amplitude and rho(tau) its largest correlation with a rival: a delay of
//! the scene's range of surfaces farther than half a main lobe from tau, whose samples all
//! lie where the reference is known (as the test takes them). A pixel of one frame's
//! amplitude-to-noise ratio r = a / sigma at K frames per delay has A = sqrt(K) r n(tau),
//! and with s = A sqrt(1 - rho^2) it passes with probability
//!
//! ```text
//!   P(s, rho) = Phi((s^2 - z^2) / (s sqrt(2 (1 + rho))))
//! ```
//!
//! (g_in + g_rival and g_in - g_rival are independent normals; the module comment of the
//! test has the derivation). S(D) = min over the range's taus of n(tau) sqrt(1 - rho(tau)^2)
//! is the set's separation per unit of r sqrt(K).
//!
//! **What the planner asks.** The predicted share of the planned pixels that pass,
//! mean_i P(sqrt(K) r_i S(D), rho), at least the stated keep share (default 0.95). A set
//! planned for precision that does not reach it at its frames is searched again, with the
//! delays free over the delayer's whole range and the cost max(K_precision, K_keep) per
//! delay, K_keep = (s_keep / (r_q S(D)))^2: the frames at which the pixel at the (1 - keep)
//! quantile of r passes with probability keep (s_keep solves P(s, 1) = keep, the rho = 1
//! form, which asks the most). The frames are then the fewest that meet both the precision
//! and the keep share.

use super::{descend_by, spread, DelayPs, Population, Problem, STEP_PS};
use crate::depth::detection::{bisect, normal_tail};
use crate::depth::reference::ReferenceCurve;

/// The share of the planned pixels the distant-hypothesis test should keep, unless stated.
pub const DEFAULT_KEEP_SHARE: f64 = 0.95;

/// The distant-hypothesis test a plan must pass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rivals {
    /// The delays tau (s) the scene's surfaces can produce: the test's rivals.
    pub range_s: (f64, f64),
    /// The test's false-alarm rate.
    pub false_alarm: f64,
    /// The share of the planned pixels the test should keep (predicted), 0 < keep < 1.
    pub keep_share: f64,
    /// Where the delays may go to separate the lobes, ps (the delayer's range).
    pub window_ps: (u32, u32),
}

/// How well a delay set tells the range's taus from their rivals (see the module comment).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Separation {
    /// S(D): the least n(tau) sqrt(1 - rho(tau)^2) over the range (0 where a template
    /// is constant).
    pub s: f64,
    /// rho at that tau (-1 where no rival exists).
    pub rho: f64,
    /// The largest rho over the range.
    pub closest: f64,
}

/// The templates of the range's taus and of the rivals, tabulated on the delayer's grid
/// over the window: a delay set's separation is then lookups and sums.
pub struct LobeTable {
    lo_ps: u32,
    /// Grid delays of the window.
    n_grid: usize,
    /// C(s - tau) for the range's taus, grid-major (`targets` values per grid delay).
    target_values: Vec<f64>,
    targets: Vec<f64>,
    /// C(s - tau_k) for the rivals, grid-major; NaN where s - tau_k lies outside the
    /// reference's domain (such a rival is not one the test weighs for that set).
    rival_values: Vec<f64>,
    rivals: Vec<f64>,
    /// A rival lies farther than this from the target's tau, s (half a main lobe).
    reach: f64,
    z: f64,
}

impl LobeTable {
    /// The table for `targets` (s; a few across the range are enough: rho varies on the
    /// scale of a lobe) and `rivals` over `rivals.window_ps`, rivals every main-lobe width
    /// / 8 (the test's grid). None when the rival range is empty.
    pub fn new(reference: &ReferenceCurve, targets: &[f64], rivals: &Rivals) -> Option<LobeTable> {
        let (lo, hi) = rivals.window_ps;
        let (dom_lo, dom_hi) = reference.domain();
        let h = reference.main_lobe_width() / 8.0;
        let n_grid = ((hi.saturating_sub(lo)) / STEP_PS) as usize + 1;
        // Rivals whose samples can lie in the domain for some delay of the window.
        let from = rivals.range_s.0.max(lo as f64 * 1e-12 - dom_hi);
        let to = rivals.range_s.1.min(hi as f64 * 1e-12 - dom_lo);
        if !(h > 0.0 && to > from) {
            return None;
        }
        let n_rivals = ((to - from) / h).floor() as usize + 1;
        let rival_taus: Vec<f64> = (0..n_rivals).map(|k| from + k as f64 * h).collect();
        let delay = |g: usize| (lo as f64 + (g as u32 * STEP_PS) as f64) * 1e-12;
        let mut target_values = Vec::with_capacity(n_grid * targets.len());
        let mut rival_values = Vec::with_capacity(n_grid * n_rivals);
        for g in 0..n_grid {
            let s = delay(g);
            target_values.extend(targets.iter().map(|&t| reference.eval(s - t)));
            rival_values.extend(rival_taus.iter().map(|&t| {
                let x = s - t;
                if (dom_lo..=dom_hi).contains(&x) {
                    reference.eval(x)
                } else {
                    f64::NAN
                }
            }));
        }
        let p = rivals.false_alarm.clamp(1e-300, 0.5);
        Some(LobeTable {
            lo_ps: lo,
            n_grid,
            target_values,
            targets: targets.to_vec(),
            rival_values,
            rivals: rival_taus,
            reach: 0.5 * reference.main_lobe_width(),
            z: bisect(0.0, 40.0, |z| normal_tail(z) > p),
        })
    }

    /// z of the test.
    pub fn z(&self) -> f64 {
        self.z
    }

    /// The separation of `delays` (ps on the delayer's grid, inside the window).
    pub fn separation(&self, delays: &[u32]) -> Separation {
        let m = delays.len();
        let rows: Vec<usize> = delays
            .iter()
            .map(|&p| (((p.saturating_sub(self.lo_ps)) / STEP_PS) as usize).min(self.n_grid - 1))
            .collect();
        let (nt, nr) = (self.targets.len(), self.rivals.len());
        // Unit rival templates, sample-major; a rival with a sample outside the domain or a
        // constant template is left out.
        let mut unit = vec![0.0; m * nr];
        let mut kept = vec![false; nr];
        for (k, keep) in kept.iter_mut().enumerate() {
            let mut mean = 0.0;
            let mut ok = true;
            for (i, &g) in rows.iter().enumerate() {
                let v = self.rival_values[g * nr + k];
                ok &= !v.is_nan();
                unit[i * nr + k] = v;
                mean += v;
            }
            if !ok {
                continue;
            }
            mean /= m as f64;
            let mut norm = 0.0;
            for i in 0..m {
                let v = unit[i * nr + k] - mean;
                unit[i * nr + k] = v;
                norm += v * v;
            }
            if norm > 0.0 {
                let inv = 1.0 / norm.sqrt();
                for i in 0..m {
                    unit[i * nr + k] *= inv;
                }
                *keep = true;
            }
        }
        let mut out = Separation {
            s: f64::INFINITY,
            rho: -1.0,
            closest: -1.0,
        };
        let mut t = vec![0.0; m];
        let mut dots = vec![0.0; nr];
        for (j, &tau) in self.targets.iter().enumerate() {
            for (v, &g) in t.iter_mut().zip(&rows) {
                *v = self.target_values[g * nt + j];
            }
            let mean = t.iter().sum::<f64>() / m as f64;
            t.iter_mut().for_each(|v| *v -= mean);
            let norm = t.iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm <= 0.0 {
                return Separation {
                    s: 0.0,
                    rho: 1.0,
                    closest: 1.0,
                };
            }
            dots.iter_mut().for_each(|d| *d = 0.0);
            for (i, &ti) in t.iter().enumerate() {
                for (d, &u) in dots.iter_mut().zip(&unit[i * nr..(i + 1) * nr]) {
                    *d += ti * u;
                }
            }
            let rho = dots
                .iter()
                .zip(&self.rivals)
                .zip(&kept)
                .filter(|((_, &tk), &k)| k && (tk - tau).abs() > self.reach)
                .map(|((&d, _), _)| d / norm)
                .fold(-1.0f64, f64::max)
                .min(1.0);
            let s = norm * (1.0 - rho * rho).max(0.0).sqrt();
            out.closest = out.closest.max(rho);
            if s < out.s {
                out.s = s;
                out.rho = rho;
            }
        }
        out
    }
}

/// P(s, rho): the probability a pixel of separation `s` (noise units) from a rival of
/// correlation `rho` passes the test at `z` (the module comment).
pub fn pass_probability(s: f64, rho: f64, z: f64) -> f64 {
    if rho <= -1.0 {
        return 1.0;
    }
    if s.is_nan() || s <= 0.0 {
        return 0.0;
    }
    let x = (s * s - z * z) / (s * (2.0 * (1.0 + rho)).sqrt());
    normal_tail(-x)
}

/// s_keep: the separation at which a pixel passes with probability `keep` against the
/// likest rival possible (rho = 1): s = z_k + sqrt(z_k^2 + z^2), Phi(z_k) = keep.
pub fn keep_separation(keep: f64, z: f64) -> f64 {
    let zk = bisect(-40.0, 40.0, |x| normal_tail(x) > 1.0 - keep);
    zk + (zk * zk + z * z).sqrt()
}

impl Population {
    /// The predicted share of the pixels the test keeps at `frames` per delay with the
    /// set's separation `sep`.
    pub fn kept_share(&self, sep: &Separation, frames: usize, z: f64) -> f64 {
        if self.snr.is_empty() {
            return f64::NAN;
        }
        let k = (frames.max(1) as f64).sqrt();
        self.snr
            .iter()
            .map(|&r| pass_probability(k * r * sep.s, sep.rho, z))
            .sum::<f64>()
            / self.snr.len() as f64
    }

    /// The fewest frames per delay (at most `max_frames`) at which the test keeps
    /// `keep` of the pixels with the set's separation `sep`; None beyond.
    pub fn frames_to_keep(
        &self,
        sep: &Separation,
        keep: f64,
        z: f64,
        max_frames: usize,
    ) -> Option<usize> {
        if sep.rho <= -1.0 || self.kept_share(sep, 1, z) >= keep {
            return Some(1);
        }
        if sep.s.is_nan() || sep.s <= 0.0 || self.kept_share(sep, max_frames, z) < keep {
            return None;
        }
        let (mut lo, mut hi) = (1usize, max_frames);
        while hi - lo > 1 {
            let mid = lo + (hi - lo) / 2;
            if self.kept_share(sep, mid, z) >= keep {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        Some(hi)
    }

    /// The (1 - keep) quantile of one frame's amplitude-to-noise ratio over the pixels.
    pub fn snr_quantile(&self, keep: f64) -> f64 {
        let mut v = self.snr.clone();
        if v.is_empty() {
            return f64::NAN;
        }
        v.sort_by(f64::total_cmp);
        let i = (((1.0 - keep) * v.len() as f64) as usize).min(v.len() - 1);
        v[i]
    }
}

/// What a plan must reach, for [`Problem::separated`].
pub(super) struct Goal {
    /// Q(h) of the target's quantile.
    pub(super) qf: f64,
    pub(super) target_m: f64,
    pub(super) max_frames: usize,
    pub(super) spacing: u32,
}

impl Problem<'_> {
    /// A set of `precise.len()` delays and its frames per delay that reach the target and
    /// keep the stated share of pixels through the distant-hypothesis test ([`lobes`]):
    /// `precise` itself where its frames for the precision already keep it, else the
    /// cheaper of it (at the frames the test needs) and a set searched over the whole
    /// delayer range for the cost max(K_precision, K_keep). None if neither reaches both
    /// within the frame limit. `own` is the precision's frames for `precise` (None beyond
    /// the limit).
    pub(super) fn separated(
        &self,
        (precise, own): (Vec<DelayPs>, Option<usize>),
        goal: &Goal,
        table: &LobeTable,
        rivals: &Rivals,
    ) -> Option<(Vec<DelayPs>, usize)> {
        let z = table.z();
        let secs = |s: &[u32]| -> Vec<f64> { s.iter().map(|&p| p as f64 * 1e-12).collect() };
        let frames = |s: &[u32]| -> Option<usize> {
            let g = self.worst_bound(&secs(s));
            let kp = self.frames_for(g, goal.qf, goal.target_m, goal.max_frames)?;
            let sep = table.separation(s);
            let kk = self
                .population
                .frames_to_keep(&sep, rivals.keep_share, z, goal.max_frames)?;
            Some(kp.max(kk))
        };
        let p: Vec<u32> = precise.iter().map(|d| d.0).collect();
        let keep = self.population.frames_to_keep(
            &table.separation(&p),
            rivals.keep_share,
            z,
            goal.max_frames,
        );
        let here = own.zip(keep).map(|(a, b)| a.max(b));
        if here.is_some() && here == own {
            return Some((precise, own?));
        }
        let (wlo, whi) = rivals.window_ps;
        let (snr_q, s_keep) = (
            self.population.snr_quantile(rivals.keep_share),
            keep_separation(rivals.keep_share, z),
        );
        let cost = |s: &[u32]| -> f64 {
            let kp = (self.worst_bound(&secs(s)) * goal.qf / goal.target_m).powi(2);
            let sep = table.separation(s);
            let kk = if sep.rho <= -1.0 {
                0.0
            } else {
                (s_keep / (snr_q * sep.s)).powi(2)
            };
            let c = kp.max(kk);
            if c.is_nan() {
                f64::INFINITY
            } else {
                c
            }
        };
        let m = p.len();
        let (nlo, nhi) = (p[0], p[m - 1]);
        let mut mixed: Vec<u32> = Problem::uniform(m.div_ceil(2), (nlo, nhi))
            .into_iter()
            .chain(Problem::uniform(m / 2, (wlo, whi)))
            .map(|d| d.0)
            .collect();
        mixed.sort_unstable();
        let mut starts = vec![p.clone()];
        let mut uniform: Vec<u32> = Problem::uniform(m, (wlo, whi))
            .iter()
            .map(|d| d.0)
            .collect();
        if spread(&mut uniform, (wlo, whi), goal.spacing) {
            starts.push(uniform);
        }
        if spread(&mut mixed, (wlo, whi), goal.spacing) {
            starts.push(mixed);
        }
        let steps = [(500, None), (100, Some(500)), (STEP_PS, Some(100))];
        let searched = starts
            .into_iter()
            .map(|s| descend_by(s, (wlo, whi), goal.spacing, &steps, cost))
            .min_by(|a, b| a.0.total_cmp(&b.0))?
            .1;
        let there = frames(&searched);
        match (here, there) {
            (Some(a), Some(b)) if a <= b => Some((precise, a)),
            (_, Some(b)) => Some((searched.into_iter().map(DelayPs).collect(), b)),
            (Some(a), None) => Some((precise, a)),
            (None, None) => None,
        }
    }
}
