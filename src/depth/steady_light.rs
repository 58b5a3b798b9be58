//! The steady-light test: a pixel whose light changed during its sweep is not one echo.
//!
//! A pixel's A + B is the light it collected, split between its two taps whatever the
//! reference's delay (eq. 15), so over a sweep's M planes it is constant but for noise
//! when nothing in front of the pixel changes. Each plane's S_k (the mean of its K
//! frames, DN) then has the model's variance sigma^2 = var(A - B) of the pixel's mean
//! A + B (`super::noise`: var(A + B) = var(A) + var(B) = var(A - B)), and
//!
//! X^2 = sum_k (S_k - S_mean)^2 / sigma^2
//!
//! is chi^2 with M - 1 degrees of freedom. A surface that moves across the pixel, a
//! shadow's edge passing over it, or a lamp switched during the sweep change its light
//! between the samples: the samples then belong to different echoes and no single-echo
//! fit, nor its bound, describes them. Beyond the chi^2 quantile of 1 - `p_fa` a valid
//! pixel becomes "mixed" (code 8), as the fit's residual test marks it: the two tests
//! share the rate `mixed_false_alarm`, so a single steady echo is marked at most twice
//! that rate. Light that flickers between frames (mains-driven lamps in the room with
//! exposures shorter than their period) breaks the test's premise: `[depth] steady_light
//! = "off"` (`pptof depth --steady-light off`) turns it off.

use super::detection::chi2_quantile;
use super::estimate::Validity;

/// The test's cut on X^2 for `planes` planes at the false-alarm rate `p_fa`; infinite
/// (nothing marked) below two planes.
pub fn cut(planes: usize, p_fa: f64) -> f64 {
    match planes {
        0 | 1 => f64::INFINITY,
        m => chi2_quantile(m - 1, p_fa),
    }
}

/// X^2 of pixel `i`: its A + B over the planes of `sum` (`n` pixels each, dark offset
/// included or not, it cancels) against one plane's noise `sd` (DN). NaN where a sample
/// or `sd` is not finite.
pub fn statistic<T: Copy + Into<f64>>(sum: &[T], n: usize, i: usize, sd: f64) -> f64 {
    let m = sum.len().checked_div(n).unwrap_or(0);
    if m < 2 || !(sd.is_finite() && sd > 0.0) {
        return f64::NAN;
    }
    let sample = |k: usize| -> f64 { sum[k * n + i].into() };
    let mean = (0..m).map(sample).sum::<f64>() / m as f64;
    let ss: f64 = (0..m).map(|k| (sample(k) - mean).powi(2)).sum();
    ss / (sd * sd)
}

/// Pixels [`mark`] takes at a time: its sums stay on the stack and each plane is read
/// in runs of this many.
const CHUNK: usize = 256;

/// Marks "mixed" the valid pixels among `validity` (pixels `first..`, with their noise
/// `sd`, one plane's standard deviation, DN) whose X^2 over `sum` (M planes of `n` pixels)
/// exceeds `cut`. Returns how many it marked. The planes are read in order, a run of
/// pixels at a time, each sample taken less the pixel's first (so the sum of squares
/// does not cancel); the result is [`statistic`]'s.
pub fn mark<T: Copy + Into<f64>>(
    sum: &[T],
    n: usize,
    first: usize,
    sd: &[f64],
    validity: &mut [u8],
    cut: f64,
) -> usize {
    let m = sum.len().checked_div(n).unwrap_or(0);
    if m < 2 || !cut.is_finite() {
        return 0;
    }
    let mut marked = 0;
    let len = validity.len().min(sd.len());
    for start in (0..len).step_by(CHUNK) {
        let run = CHUNK.min(len - start);
        let at = first + start;
        let (mut s1, mut s2) = ([0.0f64; CHUNK], [0.0f64; CHUNK]);
        let base = &sum[at..at + run];
        for k in 1..m {
            let plane = &sum[k * n + at..k * n + at + run];
            for j in 0..run {
                let x = plane[j].into() - base[j].into();
                s1[j] += x;
                s2[j] += x * x;
            }
        }
        for j in 0..run {
            let v = &mut validity[start + j];
            let s = sd[start + j];
            if *v != Validity::Valid as u8 || !(s.is_finite() && s > 0.0) {
                continue;
            }
            // The first sample is 0 in these sums; sum (x - mean)^2 = s2 - s1^2 / m.
            let x2 = (s2[j] - s1[j] * s1[j] / m as f64) / (s * s);
            if x2 > cut {
                *v = Validity::Mixed as u8;
                marked += 1;
            }
        }
    }
    marked
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::depth::noise::SensorNoise;
    use pptof_base::rng::Rng;

    /// `n` pixels of M = 16 planes, each plane's A + B drawn from the model's noise about
    /// `light(pixel, plane)` (DN above dark), and their noise levels as the light map
    /// gives them (from the mean A + B).
    fn planes(n: usize, light: impl Fn(usize, usize) -> f64, seed: u64) -> (Vec<f32>, Vec<f64>) {
        let model = SensorNoise::default();
        let m = 16;
        let mut rng = Rng::new(seed);
        let mut sum = vec![0f32; m * n];
        for k in 0..m {
            for i in 0..n {
                let s = model.dark_offset_dn + light(i, k);
                sum[k * n + i] = (s + model.variance_dn2(s, 1).sqrt() * rng.normal()) as f32;
            }
        }
        let mut sd = vec![0.0; n];
        model.sigma_map(&sum, 1, &mut sd);
        (sum, sd)
    }

    /// Steady light is marked at the rate asked (1e-2, within 4 standard errors, over
    /// 100,000 pixels from dim to bright); light that steps by a quarter mid-sweep is
    /// marked in more than 99 % of pixels, and pixels already invalid are left as they
    /// are.
    #[test]
    fn steady_light_passes_at_its_rate_and_a_changed_one_is_marked() {
        let n = 100_000;
        let p = 1e-2;
        let (sum, sd) = planes(n, |i, _| 50.0 + (i % 1000) as f64 * 20.0, 1);
        let mut v = vec![Validity::Valid as u8; n];
        let marked = mark(&sum, n, 0, &sd, &mut v, cut(16, p));
        let se = (n as f64 * p * (1.0 - p)).sqrt();
        assert!(
            (marked as f64 - n as f64 * p).abs() < 4.0 * se,
            "{marked} of {n} marked at {p}"
        );
        assert_eq!(
            v.iter().filter(|&&c| c == Validity::Mixed as u8).count(),
            marked
        );

        // A step: the second half of the planes 25 % brighter than the first's 4000 DN,
        // each plane 500 DN (7.5 sigma) from the mean.
        let (sum, sd) = planes(n, |_, k| if k < 8 { 4000.0 } else { 5000.0 }, 2);
        let mut v = vec![Validity::Valid as u8; n];
        v[0] = Validity::NoLight as u8;
        let marked = mark(&sum, n, 0, &sd, &mut v, cut(16, 1e-4));
        assert!(marked as f64 > 0.99 * n as f64, "{marked} of {n}");
        assert_eq!(v[0], Validity::NoLight as u8);

        // The blocked sums give the two-pass statistic's verdicts, from an offset first
        // pixel too.
        let (sum, sd) = planes(1000, |i, k| 100.0 + (i * k % 7) as f64 * 30.0, 3);
        let c = cut(16, 1e-2);
        let mut v = vec![Validity::Valid as u8; 700];
        mark(&sum, 1000, 300, &sd[300..], &mut v, c);
        for (j, &code) in v.iter().enumerate() {
            let x2 = statistic(&sum, 1000, 300 + j, sd[300 + j]);
            assert_eq!(
                code == Validity::Mixed as u8,
                x2 > c,
                "pixel {}: {x2}",
                300 + j
            );
        }
        assert!(v.contains(&(Validity::Mixed as u8)) && v.contains(&(Validity::Valid as u8)));

        // One plane, NaN input or an unusable noise level: nothing to test.
        assert_eq!(cut(1, p), f64::INFINITY);
        let nan = [f32::NAN, 1.0];
        assert!(statistic(&nan, 1, 0, 1.0).is_nan());
        assert!(statistic(&[1.0, 2.0], 1, 0, f64::INFINITY).is_nan());
        let mut v = [Validity::Valid as u8];
        assert_eq!(mark(&nan, 1, 0, &[1.0], &mut v, 1.0), 0);
    }
}
