//! What an estimator says about one pixel: the delay as a total path, the fitted gain and
//! offset, the Cramér–Rao bound, and a validity code with its reason.
//!
//! Outcomes are not errors: a pixel without signal or a fit that did not converge is a
//! result with a reason. Invalid pixels carry path 0 and never inf or NaN, except that a
//! pixel whose fitted peak lies outside the swept window keeps its (extrapolated) path and
//! bound; the files the tools write mark every invalid pixel NaN in `path.npy` beside the
//! code in `validity.npy`.

/// Validity codes, as stored in `validity.npy` (uint8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Validity {
    /// A delay was found inside the swept window.
    Valid = 0,
    /// No correlation signal: zero or negative gain, or a gain below the detection threshold.
    NoSignal = 1,
    /// The correlation peak lies outside the swept delays.
    PeakOutsideWindow = 2,
    /// The refinement did not bracket or reach a maximum.
    NotConverged = 3,
    /// A sample was saturated (a tap at ADC full scale).
    Saturated = 4,
    /// A sample was NaN or infinite.
    NanInput = 5,
    /// Depth only: the path cannot be placed on the pixel's ray (eq. 22 degenerate).
    DegenerateGeometry = 6,
    /// No light: A + B at the dark level by the sensor model's test
    /// ([`crate::depth::noise::SensorNoise::light_map`]).
    NoLight = 7,
    /// Mixed: no single echo explains the samples within their known noise (the fit
    /// test): a pixel whose footprint spans a depth edge ("flying pixel"); or its light
    /// changed during the sweep (`crate::depth::steady_light`), as where an edge moved
    /// across it.
    Mixed = 8,
    /// Not needed: the pixel mask (`[depth] mask`) leaves it out; it was not estimated.
    NotNeeded = 9,
    /// Ambiguous: a delay of another lobe (a side lobe of a farther or nearer surface, or
    /// a secondary peak near detection) fits the samples nearly as well
    /// ([`crate::depth::ml`]'s distant-hypothesis test).
    Ambiguous = 10,
}

impl Validity {
    /// All codes, in order.
    pub const ALL: [Validity; 11] = [
        Validity::Valid,
        Validity::NoSignal,
        Validity::PeakOutsideWindow,
        Validity::NotConverged,
        Validity::Saturated,
        Validity::NanInput,
        Validity::DegenerateGeometry,
        Validity::NoLight,
        Validity::Mixed,
        Validity::NotNeeded,
        Validity::Ambiguous,
    ];

    /// The reason in words, for logs and documents.
    pub fn reason(self) -> &'static str {
        match self {
            Validity::Valid => "valid",
            Validity::NoSignal => "no signal",
            Validity::PeakOutsideWindow => "peak outside the swept window",
            Validity::NotConverged => "not converged",
            Validity::Saturated => "saturated",
            Validity::NanInput => "NaN input",
            Validity::DegenerateGeometry => "degenerate geometry",
            Validity::NoLight => "no light",
            Validity::Mixed => "mixed",
            Validity::NotNeeded => "not needed",
            Validity::Ambiguous => "ambiguous",
        }
    }

    pub fn is_valid(self) -> bool {
        self == Validity::Valid
    }

    /// How many of `codes` carry each code, by [`Validity::reason`], every code named (0
    /// where none has it); a byte that is no code is counted as "unknown".
    pub fn counts(codes: &[u8]) -> serde_json::Map<String, serde_json::Value> {
        let mut n = [0u64; 256];
        for &c in codes {
            n[c as usize] += 1;
        }
        let mut out: serde_json::Map<String, serde_json::Value> = Validity::ALL
            .iter()
            .map(|&v| (v.reason().to_string(), n[v as usize].into()))
            .collect();
        let unknown: u64 = n[Validity::ALL.len()..].iter().sum();
        if unknown > 0 {
            out.insert("unknown".into(), unknown.into());
        }
        out
    }
}

/// One pixel's estimate. Units: metres for paths, the sweep's units for gain and offset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelEstimate {
    /// Total path c tau, metres (emitter -> target -> camera plus d_o); 0 when invalid,
    /// except for [`Validity::PeakOutsideWindow`], where it is the extrapolated estimate.
    pub path_m: f64,
    /// Gain a of m = a C(s - tau) + b.
    pub amplitude: f64,
    /// Offset b (0 when the offset is fixed at zero).
    pub offset: f64,
    /// Cramér–Rao bound of the path (standard deviation), metres; `None` when the noise is
    /// unknown and cannot be estimated from the residual, or the pixel is invalid.
    pub crlb_path_m: Option<f64>,
    pub validity: Validity,
}

impl PixelEstimate {
    /// The values a frame stores (path, amplitude, offset, bound, code): path and bound
    /// NaN unless the pixel is valid.
    #[inline]
    pub fn stored(&self) -> (f64, f64, f64, f64, u8) {
        let valid = self.validity.is_valid();
        (
            if valid { self.path_m } else { f64::NAN },
            self.amplitude,
            self.offset,
            match self.crlb_path_m {
                Some(c) if valid => c,
                _ => f64::NAN,
            },
            self.validity as u8,
        )
    }

    /// An invalid result with no numbers.
    pub fn invalid(validity: Validity) -> PixelEstimate {
        PixelEstimate {
            path_m: 0.0,
            amplitude: 0.0,
            offset: 0.0,
            crlb_path_m: None,
            validity,
        }
    }
}

/// Whether the offset b is estimated or known to be zero.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Offset {
    /// b unknown: estimated with a and tau.
    #[default]
    Free,
    /// b = 0: only a and tau.
    Zero,
}

impl Offset {
    /// Number of unknowns with tau and a.
    pub fn unknowns(self) -> usize {
        match self {
            Offset::Free => 3,
            Offset::Zero => 2,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_are_counted_by_name_every_code_named() {
        let c = Validity::counts(&[0, 0, 8, 2, 200]);
        assert_eq!(c["valid"], 2);
        assert_eq!(c["mixed"], 1);
        assert_eq!(c["peak outside the swept window"], 1);
        assert_eq!(c["no light"], 0);
        assert_eq!(c["unknown"], 1);
        assert_eq!(c.len(), Validity::ALL.len() + 1);
    }
}
