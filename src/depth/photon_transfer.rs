//! The sensor's noise measured by the photon-transfer method (EMVA 1288's): the temporal
//! variance of a tap sum against its mean.
//!
//! A + B does not depend on the reference delay, so the M planes of a sweep are M
//! exposures of the same light for every pixel: each pixel gives a mean S and an unbiased
//! temporal variance v of A + B, and by the model of [`super::noise`]
//!
//! v = (S - dark offset) / k + 2 r^2 / k^2 + 2/12   (DN^2, one frame; 1/K of it for K),
//!
//! a line whose slope is 1 / k. A dark sweep (no light at all) gives the dark offset (the
//! mean of S) and the intercept 2 r^2 / k^2 + 2/12, so r; a flat sweep (any scene with a
//! spread of brightness, kept below saturation) gives the slope. Pixels are binned by
//! their mean and the line fitted to the bins by weighted least squares (the variance of
//! a sample variance is 2 v^2 / (M - 1) per pixel), so that millions of pixels cost one
//! pass. A pixel with any sample at or above the saturation level is left out, and so is
//! a bin whose mean lies within five standard deviations of it (clipping shrinks v).

use super::noise::SensorNoise;

/// What the measurement found.
#[derive(Debug, Clone, PartialEq)]
pub struct PhotonTransfer {
    pub model: SensorNoise,
    /// Mean temporal variance of A + B with no light, DN^2 (one frame).
    pub dark_variance_dn2: f64,
    /// The flat sweep's bins: (mean above the dark offset, DN; variance, DN^2; pixels).
    pub bins: Vec<(f64, f64, usize)>,
    /// The fitted line's intercept, DN^2 (the dark variance again, from the flat sweep).
    pub intercept_dn2: f64,
    /// Pixels of the dark and the flat sweep used.
    pub pixels: (usize, usize),
}

/// Why no model came out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TransferError {
    #[error("{0}: at least 2 planes are needed for a temporal variance, it has {1}")]
    TooFewPlanes(&'static str, usize),
    #[error("{0}: no pixel below the saturation level {1} DN")]
    NoPixels(&'static str, f64),
    #[error(
        "the flat sweep's pixels span {0:.1} to {1:.1} DN above the dark level: too narrow \
         a range of light to fit a slope (needs at least 3 bins of 20 pixels)"
    )]
    NarrowRange(f64, f64),
    #[error("the fitted slope {0:e} DN per DN is not positive: no shot noise seen")]
    BadSlope(f64),
}

/// Each pixel's (mean, unbiased temporal variance) over `planes` (M planes of `pixels`
/// values), for pixels whose every sample is finite and below `saturation`.
fn pixel_stats(planes: &[f64], pixels: usize, saturation: f64) -> Vec<(f64, f64)> {
    let m = planes.len() / pixels.max(1);
    (0..pixels)
        .filter_map(|p| {
            let xs = (0..m).map(|i| planes[i * pixels + p]);
            if xs.clone().any(|x| !(x.is_finite() && x < saturation)) {
                return None;
            }
            let mean = xs.clone().sum::<f64>() / m as f64;
            let var = xs.map(|x| (x - mean).powi(2)).sum::<f64>() / (m - 1) as f64;
            Some((mean, var))
        })
        .collect()
}

/// Measure the model from a dark and a flat sweep's A + B (M x `pixels` values each,
/// `frames` frames averaged per plane), with taps `quantized` or not.
pub fn measure(
    dark: &[f64],
    flat: &[f64],
    pixels: usize,
    frames: usize,
    saturation: f64,
    quantized: bool,
) -> Result<PhotonTransfer, TransferError> {
    let k_frames = frames.max(1) as f64;
    for (name, s) in [("the dark sweep", dark), ("the flat sweep", flat)] {
        let m = s.len() / pixels.max(1);
        if m < 2 {
            return Err(TransferError::TooFewPlanes(name, m));
        }
    }
    let m_flat = flat.len() / pixels;
    let d = pixel_stats(dark, pixels, saturation);
    if d.is_empty() {
        return Err(TransferError::NoPixels("the dark sweep", saturation));
    }
    let dark_offset = d.iter().map(|s| s.0).sum::<f64>() / d.len() as f64;
    // Per frame: the planes are means of K frames.
    let dark_var = d.iter().map(|s| s.1).sum::<f64>() / d.len() as f64 * k_frames;
    let f = pixel_stats(flat, pixels, saturation);
    if f.is_empty() {
        return Err(TransferError::NoPixels("the flat sweep", saturation));
    }
    // Bins of equal width in the mean, 64 of them over the flat sweep's range.
    let (lo, hi) = f
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), s| {
            (a.min(s.0), b.max(s.0))
        });
    let nb = 64;
    let width = ((hi - lo) / nb as f64).max(f64::MIN_POSITIVE);
    let mut sums = vec![(0.0f64, 0.0f64, 0usize); nb];
    for &(mean, var) in &f {
        let b = (((mean - lo) / width) as usize).min(nb - 1);
        sums[b].0 += mean;
        sums[b].1 += var * k_frames;
        sums[b].2 += 1;
    }
    let bins: Vec<(f64, f64, usize)> = sums
        .into_iter()
        .filter(|&(_, _, n)| n >= 20)
        .map(|(s, v, n)| (s / n as f64 - dark_offset, v / n as f64, n))
        .filter(|&(x, v, _)| x + dark_offset + 5.0 * (v / k_frames).sqrt() < saturation)
        .collect();
    if bins.len() < 3 {
        return Err(TransferError::NarrowRange(
            lo - dark_offset,
            hi - dark_offset,
        ));
    }
    // Weighted least squares of v on x, weight n / v^2 (sample variances of M - 1 dof).
    let (mut sw, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &(x, v, n) in &bins {
        let w = n as f64 * (m_flat - 1) as f64 / (2.0 * v * v).max(f64::MIN_POSITIVE);
        sw += w;
        sx += w * x;
        sy += w * v;
        sxx += w * x * x;
        sxy += w * x * v;
    }
    let det = sw * sxx - sx * sx;
    let slope = (sw * sxy - sx * sy) / det;
    let intercept = (sy - slope * sx) / sw;
    if !(slope > 0.0 && slope.is_finite()) {
        return Err(TransferError::BadSlope(slope));
    }
    let k = 1.0 / slope;
    let q = if quantized { 2.0 / 12.0 } else { 0.0 };
    let read_noise_e = k * ((dark_var - q).max(0.0) / 2.0).sqrt();
    Ok(PhotonTransfer {
        model: SensorNoise {
            electrons_per_dn: k,
            read_noise_e,
            dark_offset_dn: dark_offset,
            quantized,
        },
        dark_variance_dn2: dark_var,
        bins,
        intercept_dn2: intercept,
        pixels: (d.len(), f.len()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use pptof_base::rng::Rng;

    /// Two taps per pixel with shot and read noise, rounded, as hw-sim's pixel draws them
    /// (gain 2.5 e-/DN, read noise 7 e-, black level 40 DN per tap).
    fn sweep(light_e: &dyn Fn(usize) -> f64, pixels: usize, m: usize, seed: u64) -> Vec<f64> {
        let (k, r, black) = (2.5, 7.0, 40.0);
        let mut rng = Rng::new(seed);
        let mut out = vec![0.0; m * pixels];
        for i in 0..m {
            for p in 0..pixels {
                let e = light_e(p);
                let tap = |rng: &mut Rng| {
                    let electrons = 0.5 * e + (0.5 * e).sqrt() * rng.normal() + r * rng.normal();
                    (electrons / k + black).round()
                };
                out[i * pixels + p] = tap(&mut rng) + tap(&mut rng);
            }
        }
        out
    }

    #[test]
    fn the_gain_read_noise_and_dark_level_come_back() {
        let (pixels, m) = (20_000, 16);
        let dark = sweep(&|_| 0.0, pixels, m, 1);
        let flat = sweep(&|p| 20.0 + 6000.0 * (p % 997) as f64 / 997.0, pixels, m, 2);
        let t = measure(&dark, &flat, pixels, 1, 8000.0, true).unwrap();
        let g = t.model.electrons_per_dn;
        assert!((g / 2.5 - 1.0).abs() < 0.02, "gain {g}");
        let r = t.model.read_noise_e;
        assert!((r / 7.0 - 1.0).abs() < 0.02, "read noise {r}");
        assert!((t.model.dark_offset_dn - 80.0).abs() < 0.1, "{:?}", t.model);
        // The flat sweep's intercept is the dark variance again.
        assert!(
            (t.intercept_dn2 / t.dark_variance_dn2 - 1.0).abs() < 0.1,
            "{t:?}"
        );
    }

    #[test]
    fn sweeps_that_cannot_give_a_model_say_why() {
        let dark = sweep(&|_| 0.0, 500, 8, 1);
        let one = sweep(&|_| 0.0, 500, 1, 1);
        assert!(matches!(
            measure(&one, &dark, 500, 1, 8000.0, true),
            Err(TransferError::TooFewPlanes(_, 1))
        ));
        // A flat sweep as dark as the dark one: no range of light.
        let e = measure(&dark, &dark, 500, 1, 8000.0, true).unwrap_err();
        assert!(
            matches!(
                e,
                TransferError::NarrowRange(..) | TransferError::BadSlope(_)
            ),
            "{e}"
        );
        // Everything saturated.
        let bright = sweep(&|_| 1e6, 500, 8, 3);
        assert!(matches!(
            measure(&dark, &bright, 500, 1, 8000.0, true),
            Err(TransferError::NoPixels("the flat sweep", _))
        ));
    }
}
