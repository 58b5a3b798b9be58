//! The sensor's noise, per pixel: the model behind the CRLB and the light test.
//!
//! **The noise model.** A tap of the two-tap pixel reads e electrons as e / k + black level
//! digital numbers (DN), k the conversion gain in e-/DN, with shot noise (variance e),
//! read noise (r e- RMS) and rounding to whole DN (variance 1/12 DN^2). A sample of the
//! sweep is A - B, so with S = A + B less its dark offset (the two black levels), in DN,
//!
//! var(A - B) = S / k + 2 r^2 / k^2 + 2 / 12   (DN^2, one frame),
//!
//! and the mean of K frames has 1/K of it. A + B does not depend on the delay (the light a
//! pixel collects is split between the taps, eq. 15), so one variance serves all M samples
//! of a pixel: the noise is white per pixel, as the estimator's model wants, and the mean
//! of S over the sweep's M planes estimates it. Where no A + B exists the noise is
//! estimated from the fit's residual instead (see [`NoiseSource`]).
//!
//! The thresholds of detection are derived in [`super::detection`].

use super::detection::{bisect, normal_tail};

/// The sensor's noise parameters, as measured by `pptof calibrate noise` (EMVA 1288's
/// photon-transfer method) or as the data sheet gives them.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SensorNoise {
    /// Conversion gain k, electrons per DN.
    pub electrons_per_dn: f64,
    /// Read noise of one tap, electrons RMS.
    pub read_noise_e: f64,
    /// What A + B reads with no light, DN (the two taps' black levels).
    pub dark_offset_dn: f64,
    /// Whether the taps are rounded to whole DN (adds 1/12 DN^2 per tap).
    pub quantized: bool,
}

impl From<pptof_protocol::wire::NoiseModel> for SensorNoise {
    /// The model as a `set_noise` request or a stage's setup carries it.
    fn from(m: pptof_protocol::wire::NoiseModel) -> SensorNoise {
        SensorNoise {
            electrons_per_dn: m.electrons_per_dn,
            read_noise_e: m.read_noise_e,
            dark_offset_dn: m.dark_offset_dn,
            quantized: m.quantized,
        }
    }
}

impl From<SensorNoise> for pptof_protocol::wire::NoiseModel {
    fn from(n: SensorNoise) -> pptof_protocol::wire::NoiseModel {
        pptof_protocol::wire::NoiseModel {
            electrons_per_dn: n.electrons_per_dn,
            read_noise_e: n.read_noise_e,
            dark_offset_dn: n.dark_offset_dn,
            quantized: n.quantized,
        }
    }
}

impl Default for SensorNoise {
    /// The simulated board's sensor: 1 e-/DN, 5 e- read noise, black level 64 DN per tap,
    /// a 12-bit ADC.
    fn default() -> Self {
        SensorNoise {
            electrons_per_dn: 1.0,
            read_noise_e: 5.0,
            dark_offset_dn: 128.0,
            quantized: true,
        }
    }
}

/// A noise parameter outside its range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key} = {value}: allowed: {allowed}")]
pub struct NoiseError {
    pub key: &'static str,
    pub value: f64,
    pub allowed: &'static str,
}

impl SensorNoise {
    /// The parameters' ranges: a gain above 0 and finite (up to 1e6 e-/DN), a read noise
    /// from 0 to 1e6 e-, a finite dark offset from -1e6 to 1e9 DN (below 0 where a file's
    /// black level was removed and the dark level measured a little under it).
    pub fn check(&self) -> Result<(), NoiseError> {
        let bad = |key, value, allowed| {
            Err(NoiseError {
                key,
                value,
                allowed,
            })
        };
        let k = self.electrons_per_dn;
        if !(k > 0.0 && k <= 1e6) {
            return bad("electrons_per_dn", k, "above 0, at most 1e6 e-/DN");
        }
        let r = self.read_noise_e;
        if !(0.0..=1e6).contains(&r) {
            return bad("read_noise_e", r, "0 to 1e6 e-");
        }
        let d = self.dark_offset_dn;
        if !(-1e6..=1e9).contains(&d) {
            return bad("dark_offset_dn", d, "-1e6 to 1e9 DN");
        }
        Ok(())
    }

    /// The model as the TOML file `pptof calibrate noise` writes and `[sensor] file` and
    /// `pptof depth --noise-file` read (the keys of the daemon's `[sensor]`).
    pub fn to_toml(&self, comment: &str) -> String {
        format!(
            "# {comment}\nelectrons_per_dn = {:?}\nread_noise_e = {:?}\ndark_offset_dn = {:?}\nquantized = {}\n",
            self.electrons_per_dn, self.read_noise_e, self.dark_offset_dn, self.quantized
        )
    }

    /// Read a file [`SensorNoise::to_toml`] wrote; a refusal names the file, the line, the
    /// key and its range.
    pub fn load(path: &std::path::Path) -> Result<SensorNoise, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read noise model {}: {e}", path.display()))?;
        #[derive(serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        struct File {
            electrons_per_dn: f64,
            read_noise_e: f64,
            dark_offset_dn: f64,
            #[serde(default = "yes")]
            quantized: bool,
        }
        fn yes() -> bool {
            true
        }
        let f: File = toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        let model = SensorNoise {
            electrons_per_dn: f.electrons_per_dn,
            read_noise_e: f.read_noise_e,
            dark_offset_dn: f.dark_offset_dn,
            quantized: f.quantized,
        };
        model.check().map_err(|e| {
            let line = text
                .lines()
                .position(|l| l.split('=').next().is_some_and(|k| k.trim() == e.key))
                .map_or(0, |i| i + 1);
            format!("{}:{line}: {e}", path.display())
        })?;
        Ok(model)
    }

    /// The variance of one A - B sample, DN^2, for a mean A + B of `sum_dn` (dark offset
    /// included) averaged over `frames` frames. Never below the dark floor: a sum below
    /// the dark offset is read noise alone.
    #[inline]
    pub fn variance_dn2(&self, sum_dn: f64, frames: usize) -> f64 {
        let k = self.electrons_per_dn;
        let shot = (sum_dn - self.dark_offset_dn).max(0.0) / k;
        let read = 2.0 * (self.read_noise_e / k).powi(2);
        let q = if self.quantized { 2.0 / 12.0 } else { 0.0 };
        (shot + read + q) / frames.max(1) as f64
    }

    /// The light test: z = (mean A + B - dark offset) / its standard deviation with no
    /// light, sqrt((2 r^2 / k^2 + rounding) / (M K)) for the mean of M planes of K frames;
    /// a pixel has light when z >= the normal quantile of 1 - `p_fa`. Returns that
    /// quantile. Under "no light" z is standard normal (Gaussian read noise), so unlit
    /// pixels pass at the rate p_fa.
    pub fn light_threshold(p_fa: f64) -> f64 {
        let p = if p_fa.is_nan() {
            1e-6
        } else {
            p_fa.clamp(1e-300, 0.5)
        };
        bisect(0.0, 40.0, |z| normal_tail(z) > p)
    }

    /// [`SensorNoise::sigma_map`] and the light test in one pass: a pixel without light
    /// (see [`SensorNoise::light_threshold`]) gets an infinite sigma, which no
    /// detection passes, and the frame marks it [`crate::depth::Validity::NoLight`]
    /// ([`crate::depth::frame::mark_no_light`]). Returns how many pixels had no light.
    pub fn light_map<T: Copy + Into<f64>>(
        &self,
        sum: &[T],
        frames: usize,
        p_fa: f64,
        sigma: &mut [f64],
    ) -> usize {
        let m = plane_means(sum, sigma);
        let dark_sd = (self.variance_dn2(self.dark_offset_dn, frames) / m.max(1) as f64).sqrt();
        let cut = self.dark_offset_dn + Self::light_threshold(p_fa) * dark_sd;
        let (inv_k, inv_f) = (1.0 / self.electrons_per_dn, 1.0 / frames.max(1) as f64);
        let floor = self.variance_dn2(self.dark_offset_dn, 1);
        let d = self.dark_offset_dn;
        let mut dark = 0;
        // Branch-free, so the loop runs in vectors: the variance of variance_dn2 with its
        // divisions taken out.
        for s in sigma.iter_mut() {
            let mean = *s;
            let excess = mean - d;
            let shot = if excess > 0.0 { excess } else { 0.0 } * inv_k;
            let sd = ((shot + floor) * inv_f).sqrt();
            let unlit = mean < cut;
            dark += unlit as usize;
            *s = if unlit {
                f64::INFINITY
            } else if mean.is_finite() {
                sd
            } else {
                f64::NAN
            };
        }
        dark
    }

    /// Every pixel's noise standard deviation, DN, from the sweep's A + B (`sum`, M planes
    /// of `sigma.len()` pixels, dark offset included) averaged over `frames` frames per
    /// delay: the mean of A + B over the planes into [`SensorNoise::variance_dn2`]. A pixel
    /// whose A + B is not finite gets NaN (the estimator flags its samples anyway).
    pub fn sigma_map<T: Copy + Into<f64>>(&self, sum: &[T], frames: usize, sigma: &mut [f64]) {
        plane_means(sum, sigma);
        for s in sigma.iter_mut() {
            let mean = *s;
            *s = if mean.is_finite() {
                self.variance_dn2(mean, frames).sqrt()
            } else {
                f64::NAN
            };
        }
    }
}

/// Each pixel's mean over the M planes of `sum` into `out` (one value per pixel); returns
/// M. The pixels go in blocks of [`MEAN_BLOCK`], each block's sums kept in the cache over
/// all M planes (a whole frame's sums, 1.2 MB at 640x240, would stream through memory
/// once per plane).
fn plane_means<T: Copy + Into<f64>>(sum: &[T], out: &mut [f64]) -> usize {
    let n = out.len();
    let m = sum.len().checked_div(n).unwrap_or(0);
    assert_eq!(m * n, sum.len(), "A + B is M planes of the frame");
    let inv = 1.0 / m.max(1) as f64;
    for (b, block) in out.chunks_mut(MEAN_BLOCK).enumerate() {
        let first = b * MEAN_BLOCK;
        block.fill(0.0);
        for i in 0..m {
            let plane = &sum[i * n + first..i * n + first + block.len()];
            for (s, &v) in block.iter_mut().zip(plane) {
                *s += v.into();
            }
        }
        block.iter_mut().for_each(|s| *s *= inv);
    }
    m
}

/// Pixels per block of [`plane_means`]: 16 kB of sums.
const MEAN_BLOCK: usize = 2048;

/// Where a frame's noise level, and so its CRLB and detection, came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoiseSource {
    /// The sensor model from each pixel's A + B.
    Model,
    /// Each pixel's own fit residual, with M - 3 degrees of freedom (M - 2 with the offset
    /// fixed at zero): used where no A + B exists.
    Residual,
    /// One standard deviation given for every pixel.
    Given,
}

impl NoiseSource {
    /// The name frames and JSON lines carry.
    pub fn name(self) -> &'static str {
        match self {
            NoiseSource::Model => "model",
            NoiseSource::Residual => "residual",
            NoiseSource::Given => "given",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_model_variance_adds_shot_read_and_rounding() {
        let s = SensorNoise::default();
        // 1000 e- of A + B above the dark offset at 1 e-/DN: 1000 + 50 + 1/6.
        let v = s.variance_dn2(1128.0, 1);
        assert!((v - (1000.0 + 50.0 + 1.0 / 6.0)).abs() < 1e-9, "{v}");
        assert!((s.variance_dn2(1128.0, 4) - v / 4.0).abs() < 1e-9);
        // Below the dark level: read noise and rounding only.
        assert!((s.variance_dn2(100.0, 1) - (50.0 + 1.0 / 6.0)).abs() < 1e-12);
        let mut sigma = vec![0.0; 2];
        s.sigma_map(&[128.0, 1128.0, 128.0, 1128.0], 1, &mut sigma);
        assert!((sigma[0] - (50.0f64 + 1.0 / 6.0).sqrt()).abs() < 1e-12);
        assert!((sigma[1] - v.sqrt()).abs() < 1e-12);
        s.sigma_map(&[f32::NAN, 1128.0, 128.0, 1128.0], 1, &mut sigma);
        assert!(sigma[0].is_nan());
    }

    #[test]
    fn impossible_parameters_are_named_with_their_range() {
        let ok = SensorNoise::default();
        assert!(ok.check().is_ok());
        for (bad, key) in [
            (
                SensorNoise {
                    electrons_per_dn: 0.0,
                    ..ok
                },
                "electrons_per_dn",
            ),
            (
                SensorNoise {
                    electrons_per_dn: f64::NAN,
                    ..ok
                },
                "electrons_per_dn",
            ),
            (
                SensorNoise {
                    read_noise_e: -1.0,
                    ..ok
                },
                "read_noise_e",
            ),
            (
                SensorNoise {
                    read_noise_e: f64::INFINITY,
                    ..ok
                },
                "read_noise_e",
            ),
            (
                SensorNoise {
                    dark_offset_dn: f64::NAN,
                    ..ok
                },
                "dark_offset_dn",
            ),
        ] {
            let e = bad.check().unwrap_err();
            assert_eq!(e.key, key);
            assert!(e.to_string().contains("allowed"), "{e}");
        }
    }
}
