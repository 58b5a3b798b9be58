//! Delay sets in the time-shift domain (paper section IV-B): uniform, pseudo-random,
//! sparse ruler, explicit; mapped onto a window and snapped to the delayer's grid.
//!
//! A scheme gives M marks on an integer grid 0..=L; the window [start, start + width]
//! maps mark k to start + k width / L. Every delay is then snapped to the delayer's 10 ps
//! grid, and the snapped value is what the estimator uses: the paper's off-grid mismatch
//! (section IV-B.3) is removed at its root.

use crate::device::delay::{DelayPs, GRID_PS};
use pptof_base::rng::Rng;

/// Minimal (optimal) sparse rulers for small M: M marks measuring every distance 0..=L
/// with the largest possible L. M = 8 is the paper's {0, 1, 2, 11, 15, 18, 21, 23}.
pub const MINIMAL_RULERS: &[&[u32]] = &[
    &[0, 1],
    &[0, 1, 3],
    &[0, 1, 4, 6],
    &[0, 1, 4, 7, 9],
    &[0, 1, 2, 6, 10, 13],
    &[0, 1, 2, 6, 10, 14, 17],
    &[0, 1, 2, 11, 15, 18, 21, 23],
    &[0, 1, 2, 14, 18, 21, 24, 27, 29],
    &[0, 1, 3, 6, 13, 20, 27, 31, 35, 36],
];

/// How the marks of a delay set are placed.
#[derive(Debug, Clone, PartialEq)]
pub enum Scheme {
    /// M equally spaced marks.
    Uniform,
    /// M distinct marks drawn from a fine grid, from a seed (sorted).
    Random { seed: u64 },
    /// A sparse ruler: minimal for M <= 10, Wichmann W(r, s) above.
    SparseRuler,
    /// Delays given explicitly, seconds (mapped onto nothing: taken as they are).
    Explicit(Vec<f64>),
}

/// Why a delay set cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DelaySetError {
    #[error("a delay set needs at least 2 delays, got {0}")]
    TooFew(usize),
    #[error("window [{start} s, {end} s] is not inside the delayer's range 0..{max} s")]
    Window { start: f64, end: f64, max: f64 },
    #[error("after snapping to the {GRID_PS} ps grid, delays {0} and {1} coincide; use fewer delays or a wider window")]
    Collision(DelayPs, DelayPs),
    #[error("explicit delay {0} s is not a finite, non-negative delay")]
    BadDelay(f64),
}

/// Wichmann ruler W(r, s): marks from the segment lengths
/// 1^r, (r+1), (2r+1)^r, (4r+3)^s, (2r+2)^(r+1), 1^r. It has 4r + s + 3 marks and length
/// 4r(r + s + 2) + 3(s + 1), and measures every distance up to its length.
pub fn wichmann(r: u32, s: u32) -> Vec<u32> {
    let mut segments = Vec::new();
    segments.extend(std::iter::repeat_n(1, r as usize));
    segments.push(r + 1);
    segments.extend(std::iter::repeat_n(2 * r + 1, r as usize));
    segments.extend(std::iter::repeat_n(4 * r + 3, s as usize));
    segments.extend(std::iter::repeat_n(2 * r + 2, r as usize + 1));
    segments.extend(std::iter::repeat_n(1, r as usize));
    let mut marks = vec![0];
    for seg in segments {
        marks.push(marks[marks.len() - 1] + seg);
    }
    marks
}

/// A sparse ruler with exactly `m` marks: the minimal one for m <= 10, otherwise the
/// longest Wichmann ruler with m marks.
pub fn sparse_ruler(m: usize) -> Vec<u32> {
    if (2..=MINIMAL_RULERS.len() + 1).contains(&m) {
        return MINIMAL_RULERS[m - 2].to_vec();
    }
    // Wichmann rulers have 4r + s + 3 marks: pick r to maximise the length for this m.
    let mut best: Option<Vec<u32>> = None;
    for r in 0..=(m.saturating_sub(3) / 4) as u32 {
        let s = m as i64 - 4 * r as i64 - 3;
        if s < 0 {
            continue;
        }
        let w = wichmann(r, s as u32);
        if best
            .as_ref()
            .is_none_or(|b| w[w.len() - 1] > b[b.len() - 1])
        {
            best = Some(w);
        }
    }
    best.unwrap_or_else(|| (0..m as u32).collect())
}

/// Whether `marks` measure every distance 0..=max(marks).
pub fn measures_every_distance(marks: &[u32]) -> bool {
    let len = marks.iter().copied().max().unwrap_or(0) as usize;
    let mut seen = vec![false; len + 1];
    for &a in marks {
        for &b in marks {
            if b >= a {
                seen[(b - a) as usize] = true;
            }
        }
    }
    seen.into_iter().all(|s| s)
}

/// Marks 0..=L of a scheme with `m` delays.
fn marks(scheme: &Scheme, m: usize) -> (Vec<u32>, u32) {
    match scheme {
        Scheme::Uniform => ((0..m as u32).collect(), (m as u32).saturating_sub(1).max(1)),
        Scheme::Random { seed } => {
            // M distinct marks out of a fine grid of 1000 steps, both ends included so the
            // set spans the window like the others.
            let fine = 1000u32;
            let mut rng = Rng::new(*seed);
            let mut set = std::collections::BTreeSet::from([0, fine]);
            while set.len() < m {
                set.insert(1 + rng.below(fine as u64 - 1) as u32);
            }
            (set.into_iter().collect(), fine)
        }
        Scheme::SparseRuler => {
            let r = sparse_ruler(m);
            let l = *r.last().unwrap_or(&1);
            (r, l.max(1))
        }
        Scheme::Explicit(_) => (Vec::new(), 1),
    }
}

/// A delay set of `m` delays over [start, start + width] seconds, snapped to the 10 ps grid,
/// checked against the delayer's maximum `max_s`.
pub fn delay_set(
    scheme: &Scheme,
    m: usize,
    start: f64,
    width: f64,
    max_s: f64,
) -> Result<Vec<DelayPs>, DelaySetError> {
    let snapped: Vec<DelayPs> = if let Scheme::Explicit(list) = scheme {
        if list.len() < 2 {
            return Err(DelaySetError::TooFew(list.len()));
        }
        let mut out = Vec::with_capacity(list.len());
        for &d in list {
            if !(d.is_finite() && d >= 0.0) {
                return Err(DelaySetError::BadDelay(d));
            }
            if d > max_s + 0.5e-12 * GRID_PS as f64 {
                return Err(DelaySetError::Window {
                    start: d,
                    end: d,
                    max: max_s,
                });
            }
            out.push(snap(d));
        }
        out
    } else {
        if m < 2 {
            return Err(DelaySetError::TooFew(m));
        }
        let end = start + width;
        if !(start >= 0.0 && width > 0.0 && end <= max_s + 1e-15) {
            return Err(DelaySetError::Window {
                start,
                end,
                max: max_s,
            });
        }
        let (marks, len) = marks(scheme, m);
        marks
            .iter()
            .map(|&k| snap(start + k as f64 * width / len as f64))
            .collect()
    };
    let mut sorted = snapped.clone();
    sorted.sort();
    for w in sorted.windows(2) {
        if w[0] == w[1] {
            return Err(DelaySetError::Collision(w[0], w[1]));
        }
    }
    Ok(snapped)
}

/// The delay on the 10 ps grid nearest to `seconds`.
pub fn snap(seconds: f64) -> DelayPs {
    let steps = (seconds / (GRID_PS as f64 * 1e-12)).round().max(0.0);
    DelayPs(steps as u32 * GRID_PS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimal_rulers_measure_every_distance_and_match_the_paper() {
        for r in MINIMAL_RULERS {
            assert!(measures_every_distance(r), "{r:?}");
        }
        assert_eq!(sparse_ruler(4), vec![0, 1, 4, 6]);
        assert_eq!(sparse_ruler(8), vec![0, 1, 2, 11, 15, 18, 21, 23]);
    }

    #[test]
    fn wichmann_rulers_measure_every_distance() {
        for r in 0..5 {
            for s in 0..8 {
                let w = wichmann(r, s);
                assert_eq!(w.len() as u32, 4 * r + s + 3);
                assert_eq!(w[w.len() - 1], 4 * r * (r + s + 2) + 3 * (s + 1));
                assert!(measures_every_distance(&w), "W({r},{s}) = {w:?}");
            }
        }
        // W(2, 5) is the paper's example type; larger M use the longest Wichmann ruler.
        assert_eq!(wichmann(2, 5).len(), 16);
        let r16 = sparse_ruler(16);
        assert_eq!(r16.len(), 16);
        assert!(measures_every_distance(&r16));
        for m in 11..40 {
            let r = sparse_ruler(m);
            assert_eq!(r.len(), m);
            assert!(measures_every_distance(&r), "m = {m}");
        }
    }

    #[test]
    fn sets_map_onto_the_window_and_snap_to_the_grid() {
        let max = 50e-9;
        let u = delay_set(&Scheme::Uniform, 4, 0.0, 37.5e-9, max).unwrap();
        assert_eq!(
            u,
            vec![
                DelayPs(0),
                DelayPs(12_500),
                DelayPs(25_000),
                DelayPs(37_500)
            ]
        );
        let s = delay_set(&Scheme::SparseRuler, 4, 1e-9, 30e-9, max).unwrap();
        // Marks {0, 1, 4, 6} over 30 ns: 1, 6, 21, 31 ns.
        assert_eq!(
            s,
            vec![
                DelayPs(1_000),
                DelayPs(6_000),
                DelayPs(21_000),
                DelayPs(31_000)
            ]
        );
        let odd = delay_set(&Scheme::Uniform, 3, 0.0, 10.001e-9, max).unwrap();
        assert_eq!(
            odd[1],
            DelayPs(5_000),
            "5.0005 ns snaps to the nearest 10 ps"
        );
        let r1 = delay_set(&Scheme::Random { seed: 9 }, 8, 0.0, 50e-9, max).unwrap();
        let r2 = delay_set(&Scheme::Random { seed: 9 }, 8, 0.0, 50e-9, max).unwrap();
        assert_eq!(r1, r2);
        assert_eq!(r1.len(), 8);
        assert_eq!((r1[0], r1[7]), (DelayPs(0), DelayPs(50_000)));
        assert!(r1.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn bad_sets_are_errors() {
        let max = 50e-9;
        assert!(matches!(
            delay_set(&Scheme::Uniform, 4, 20e-9, 40e-9, max),
            Err(DelaySetError::Window { .. })
        ));
        assert!(matches!(
            delay_set(&Scheme::Uniform, 1, 0.0, 10e-9, max),
            Err(DelaySetError::TooFew(1))
        ));
        assert!(matches!(
            delay_set(&Scheme::Uniform, 40, 0.0, 0.2e-9, max),
            Err(DelaySetError::Collision(..))
        ));
        assert!(matches!(
            delay_set(&Scheme::Explicit(vec![]), 0, 0.0, 0.0, max),
            Err(DelaySetError::TooFew(0))
        ));
        assert!(matches!(
            delay_set(&Scheme::Explicit(vec![1e-9, f64::NAN]), 0, 0.0, 0.0, max),
            Err(DelaySetError::BadDelay(_))
        ));
        let e = delay_set(&Scheme::Explicit(vec![1.004e-9, 2e-9]), 0, 0.0, 0.0, max).unwrap();
        assert_eq!(e, vec![DelayPs(1_000), DelayPs(2_000)]);
    }
}
