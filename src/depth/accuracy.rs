//! How well a depth frame keeps its promises, against a simulated scene's ground truth:
//! unlit pixels must not be marked valid, lit ones must, and a valid pixel's path error
//! must follow the CRLB it reports (a Gaussian puts 99.73 % within 3 sigma, 99.994 %
//! within 4 and 5.7e-7 beyond 5).
//!
//! The same figures for `pptof depth --truth`, `pptof grab --truth` and `pptof study
//! scene`, under the JSON keys of [`Accuracy::to_json`].

use super::Validity;

/// A frame's ground truth, per pixel (row-major H x W).
#[derive(Debug, Clone, Copy)]
pub struct Truth<'a> {
    /// Total path incl. d_o, metres (meaningless where nothing is hit).
    pub path_m: &'a [f64],
    /// z in the camera frame, metres.
    pub depth_m: &'a [f64],
    /// Whether the ray hits an object.
    pub hit: &'a [bool],
    /// Whether the lamp lights what the pixel sees (some signal reaches it).
    pub lit: &'a [bool],
    /// Whether the pixel sees more than one path (a depth edge within its footprint);
    /// None when the render has one ray per pixel.
    pub mixed: Option<&'a [bool]>,
}

/// One frame's outputs (row-major H x W): path and bound NaN where invalid.
#[derive(Debug, Clone, Copy)]
pub struct Outputs<'a> {
    pub validity: &'a [u8],
    pub path_m: &'a [f64],
    pub crlb_m: &'a [f64],
    /// z-depth, metres, when the geometry was placed.
    pub depth_m: Option<&'a [f64]>,
}

/// The figures, over one or more frames.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Accuracy {
    pub pixels: usize,
    pub valid: usize,
    /// Valid pixels that no light reaches: detections of noise.
    pub unlit_valid: usize,
    pub lit: usize,
    pub lit_valid: usize,
    /// Lit pixels the truth does not call mixed, and how many of them are valid.
    pub unmixed_lit: usize,
    pub unmixed_lit_valid: usize,
    /// Valid pixels that are lit and unmixed with a finite bound: those judged below.
    pub judged: usize,
    pub within_3: usize,
    pub within_4: usize,
    pub beyond_5: usize,
    /// Valid pixels seen as mixed by the truth.
    pub mixed_valid: usize,
    /// Valid, mixed pixels beyond 5 bounds.
    pub mixed_beyond_5: usize,
    /// |z error| (or |path error| without depth) of every valid pixel with a hit, sorted.
    abs_errors: Vec<f64>,
    /// Whether `abs_errors` are z errors (else path errors).
    z: bool,
}

impl Accuracy {
    /// Add one frame.
    pub fn add(&mut self, out: Outputs, truth: Truth) {
        let n = out.validity.len();
        self.pixels += n;
        self.z = out.depth_m.is_some();
        for i in 0..n {
            let lit = truth.lit[i];
            let mixed = truth.mixed.is_some_and(|m| m[i]);
            self.lit += lit as usize;
            self.unmixed_lit += (lit && !mixed) as usize;
            if out.validity[i] != Validity::Valid as u8 {
                continue;
            }
            self.unmixed_lit_valid += (lit && !mixed) as usize;
            self.valid += 1;
            self.unlit_valid += !lit as usize;
            self.lit_valid += lit as usize;
            let e = (out.path_m[i] - truth.path_m[i]).abs();
            let c = out.crlb_m[i];
            if truth.hit[i] {
                let err = match out.depth_m {
                    Some(d) => (d[i] - truth.depth_m[i]).abs(),
                    None => e,
                };
                if err.is_finite() {
                    self.abs_errors.push(err);
                }
            }
            if mixed {
                self.mixed_valid += 1;
                self.mixed_beyond_5 += beyond(e, 5.0 * c) as usize;
            }
            if lit && !mixed && c.is_finite() && truth.hit[i] {
                self.judged += 1;
                self.within_3 += (e <= 3.0 * c) as usize;
                self.within_4 += (e <= 4.0 * c) as usize;
                self.beyond_5 += beyond(e, 5.0 * c) as usize;
            }
        }
        self.abs_errors.sort_by(f64::total_cmp);
    }

    /// The q-quantile of the absolute errors (None without any).
    pub fn quantile(&self, q: f64) -> Option<f64> {
        let e = &self.abs_errors;
        (!e.is_empty()).then(|| e[((e.len() - 1) as f64 * q).round() as usize])
    }

    fn ratio(a: usize, b: usize) -> Option<f64> {
        (b > 0).then(|| a as f64 / b as f64)
    }

    /// Fraction of the lit pixels that are valid.
    pub fn lit_valid_fraction(&self) -> Option<f64> {
        Self::ratio(self.lit_valid, self.lit)
    }

    /// Fractions of the judged pixels within 3 and 4 bounds and beyond 5.
    pub fn crlb_fractions(&self) -> [Option<f64>; 3] {
        [self.within_3, self.within_4, self.beyond_5].map(|k| Self::ratio(k, self.judged))
    }

    /// The figures as JSON: `unlit_valid`, `lit_valid_fraction`, `path_within_3crlb`,
    /// `path_within_4crlb`, `path_beyond_5crlb`, `median_abs_error_m`, `p95_abs_error_m`,
    /// `p99_abs_error_m`, `worst_abs_error_m` (z errors when depth was placed, else path
    /// errors, as `error_of` says), `valid_fraction`, `judged`, and for mixed pixels
    /// `mixed_valid` and `mixed_beyond_5crlb_fraction_of_valid`.
    pub fn to_json(&self) -> serde_json::Value {
        let [w3, w4, b5] = self.crlb_fractions();
        serde_json::json!({
            "valid_fraction": Self::ratio(self.valid, self.pixels),
            "unlit_valid": self.unlit_valid,
            "lit_valid_fraction": self.lit_valid_fraction(),
            "unmixed_lit_valid_fraction": Self::ratio(self.unmixed_lit_valid, self.unmixed_lit),
            "judged": self.judged,
            "path_within_3crlb": w3,
            "path_within_4crlb": w4,
            "path_beyond_5crlb": b5,
            "mixed_valid": self.mixed_valid,
            "beyond_5crlb_fraction_of_valid":
                Self::ratio(self.beyond_5 + self.mixed_beyond_5, self.valid),
            "error_of": if self.z { "z" } else { "path" },
            "median_abs_error_m": self.quantile(0.5),
            "p95_abs_error_m": self.quantile(0.95),
            "p99_abs_error_m": self.quantile(0.99),
            "worst_abs_error_m": self.quantile(1.0),
        })
    }
}

/// Whether error `e` is beyond `bound`, a NaN bound counting as beyond.
fn beyond(e: f64, bound: f64) -> bool {
    e.partial_cmp(&bound).is_none_or(|o| o.is_gt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn figures_count_what_they_say() {
        // Pixel 0: lit, valid, error 1 bound; 1: lit, valid, error 3.5 bounds; 2: lit,
        // valid, 6 bounds; 3: unlit but valid; 4: lit, invalid; 5: unlit, invalid.
        let v = Validity::Valid as u8;
        let ns = Validity::NoSignal as u8;
        let truth_path = [1.0; 6];
        let truth = Truth {
            path_m: &truth_path,
            depth_m: &[0.5; 6],
            hit: &[true; 6],
            lit: &[true, true, true, false, true, false],
            mixed: None,
        };
        let path = [1.01, 1.035, 1.06, 1.7, f64::NAN, f64::NAN];
        let out = Outputs {
            validity: &[v, v, v, v, ns, ns],
            path_m: &path,
            crlb_m: &[0.01, 0.01, 0.01, 0.01, f64::NAN, f64::NAN],
            depth_m: None,
        };
        let mut a = Accuracy::default();
        a.add(out, truth);
        assert_eq!(
            (a.valid, a.unlit_valid, a.lit, a.lit_valid, a.judged),
            (4, 1, 4, 3, 3)
        );
        assert_eq!((a.within_3, a.within_4, a.beyond_5), (1, 2, 1));
        assert_eq!(a.lit_valid_fraction(), Some(0.75));
        assert!((a.quantile(1.0).unwrap() - 0.7).abs() < 1e-12);
        let j = a.to_json();
        assert_eq!(j["unlit_valid"], 1);
        assert_eq!(j["error_of"], "path");
    }
}
