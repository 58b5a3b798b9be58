//! Calibration of the reference curve from a sweep over a plane at a known distance
//! (paper section VI-E), which also yields the depth offset d_o.
//!
//! Over a plane the geometric path g_p = |E - T_p| + |T_p - R| of every pixel is known. In
//! a dark room (no ambient light) each sample is A - B = a_p C(s - tau_p) with
//! A + B = a_p and tau_p = (g_p + d_o) / c (docs/forward-model.md), so
//!
//! (A - B) / (A + B) = C(x - d_o / c)   at   x = s - g_p / c.
//!
//! Pixels at different distances put their M samples at different lags, so a plane fills
//! in the curve far more densely than the delay grid. The samples are averaged in lag
//! bins; bins with fewer than a quarter of the median count (the ends of the lag range,
//! seen by few pixels) are dropped. The curve's lag origin and d_o trade off against each other; the convention is
//! that the calibrated C peaks at zero lag (as the forward model's does with the threshold
//! at the mean), which fixes d_o = c x_peak.

use super::reference::{ReferenceCurve, ReferenceError};
use pptof_base::units::SPEED_OF_LIGHT;

/// Why a calibration failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CalibrationError {
    #[error("only {0} lag bins received samples; the plane sweep must cover the correlation peak with at least 8")]
    TooFewBins(usize),
    #[error("no pixel had usable samples (A + B within {0:?} in every delay, and a known path)")]
    NoPixels((f64, f64)),
    #[error("the calibrated curve peaks at its end (lag {0:e} s): sweep further past the peak")]
    PeakAtEnd(f64),
    #[error(transparent)]
    Reference(#[from] ReferenceError),
}

/// The result of a calibration.
#[derive(Debug, Clone)]
pub struct Calibration {
    /// C(x) with its peak at x = 0.
    pub reference: ReferenceCurve,
    /// The fixed path offset d_o of eq. 21, metres.
    pub depth_offset_m: f64,
    /// Pixels that contributed.
    pub pixels_used: usize,
}

/// Calibrate from a sweep: `diff` and `sum` are A - B and A + B, M x `pixels` row-major;
/// `path_m` the geometric path per pixel (NaN where unknown); `bin` the lag bin width,
/// seconds; pixels with A + B outside `sum_range` (too dark, or saturated) in any sample
/// are skipped.
pub fn calibrate(
    diff: &[f64],
    sum: &[f64],
    delays: &[f64],
    path_m: &[f64],
    bin: f64,
    sum_range: (f64, f64),
) -> Result<Calibration, CalibrationError> {
    let pixels = path_m.len();
    let m = delays.len();
    assert_eq!(diff.len(), m * pixels);
    assert_eq!(sum.len(), m * pixels);
    let usable: Vec<usize> = (0..pixels)
        .filter(|&p| {
            path_m[p].is_finite()
                && (0..m).all(|i| {
                    let s = sum[i * pixels + p];
                    s > sum_range.0 && s < sum_range.1 && diff[i * pixels + p].is_finite()
                })
        })
        .collect();
    if usable.is_empty() {
        return Err(CalibrationError::NoPixels(sum_range));
    }
    let lag = |i: usize, p: usize| delays[i] - path_m[p] / SPEED_OF_LIGHT;
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &p in &usable {
        for i in 0..m {
            lo = lo.min(lag(i, p));
            hi = hi.max(lag(i, p));
        }
    }
    let nbins = ((hi - lo) / bin).floor() as usize + 1;
    let mut acc = vec![(0.0f64, 0usize); nbins];
    for &p in &usable {
        for i in 0..m {
            let k = (((lag(i, p) - lo) / bin) as usize).min(nbins - 1);
            acc[k].0 += diff[i * pixels + p] / sum[i * pixels + p];
            acc[k].1 += 1;
        }
    }
    // Bins at the ends of the lag range see few pixels; keep those with at least a quarter
    // of the median count so their noise does not masquerade as structure.
    let mut counts: Vec<usize> = acc.iter().map(|a| a.1).filter(|&c| c > 0).collect();
    counts.sort_unstable();
    let min_count = counts.get(counts.len() / 2).map_or(1, |&c| (c / 4).max(1));
    let (xs, ys): (Vec<f64>, Vec<f64>) = acc
        .iter()
        .enumerate()
        .filter(|(_, a)| a.1 >= min_count)
        .map(|(k, a)| (lo + (k as f64 + 0.5) * bin, a.0 / a.1 as f64))
        .unzip();
    if xs.len() < 8 {
        return Err(CalibrationError::TooFewBins(xs.len()));
    }
    // Peak: a least-squares parabola over the top of the lobe (the bins within a quarter
    // of its half-maximum width of the largest bin): hundreds of bins average the noise
    // that makes the single largest bin wander over the flat top.
    let k = ys
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map_or(0, |(k, _)| k);
    if k == 0 || k == xs.len() - 1 {
        return Err(CalibrationError::PeakAtEnd(xs[k]));
    }
    let half = 0.5 * ys[k];
    let left = (0..k)
        .rev()
        .find(|&j| ys[j] < half)
        .map_or(xs[0], |j| xs[j]);
    let right = (k..xs.len())
        .find(|&j| ys[j] < half)
        .map_or(xs[xs.len() - 1], |j| xs[j]);
    let reach = 0.25 * (right - left);
    let top: Vec<(f64, f64)> = xs
        .iter()
        .zip(&ys)
        .filter(|(&x, _)| (x - xs[k]).abs() <= reach)
        .map(|(&x, &y)| (x - xs[k], y))
        .collect();
    let peak = xs[k] + parabola_vertex(&top).unwrap_or(0.0).clamp(-reach, reach);
    if peak <= xs[0] || peak >= xs[xs.len() - 1] {
        return Err(CalibrationError::PeakAtEnd(peak));
    }
    let reference = ReferenceCurve::new(xs.iter().map(|x| x - peak).collect(), ys)?;
    Ok(Calibration {
        reference,
        depth_offset_m: peak * SPEED_OF_LIGHT,
        pixels_used: usable.len(),
    })
}

/// The vertex of the least-squares parabola through `points` (x, y), if it opens downward.
fn parabola_vertex(points: &[(f64, f64)]) -> Option<f64> {
    if points.len() < 3 {
        return None;
    }
    // Normal equations in a scaled variable for conditioning.
    let scale = points
        .iter()
        .map(|p| p.0.abs())
        .fold(0.0, f64::max)
        .max(f64::MIN_POSITIVE);
    let mut s = [0.0f64; 5];
    let mut t = [0.0f64; 3];
    for &(x, y) in points {
        let u = x / scale;
        let mut p = 1.0;
        for (k, sk) in s.iter_mut().enumerate() {
            *sk += p;
            if k < 3 {
                t[k] += p * y;
            }
            p *= u;
        }
    }
    // Solve [[s0 s1 s2] [s1 s2 s3] [s2 s3 s4]] (c0 c1 c2) = t by Cramer's rule.
    let det3 = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let a = [[s[0], s[1], s[2]], [s[1], s[2], s[3]], [s[2], s[3], s[4]]];
    let d = det3(a);
    if d == 0.0 {
        return None;
    }
    let mut a1 = a;
    let mut a2 = a;
    for r in 0..3 {
        a1[r][1] = t[r];
        a2[r][2] = t[r];
    }
    let (c1, c2) = (det3(a1) / d, det3(a2) / d);
    (c2 < 0.0).then(|| -c1 / (2.0 * c2) * scale)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parabola_vertex_of_exact_and_noisy_points() {
        let pts: Vec<(f64, f64)> = (-10..=10)
            .map(|i| {
                (
                    i as f64 * 1e-10,
                    1.0 - (i as f64 * 1e-10 - 3e-11).powi(2) * 1e18,
                )
            })
            .collect();
        assert!((parabola_vertex(&pts).unwrap() - 3e-11).abs() < 1e-20);
        let up: Vec<(f64, f64)> = pts.iter().map(|&(x, y)| (x, -y)).collect();
        assert!(parabola_vertex(&up).is_none());
    }
}
