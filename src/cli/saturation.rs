//! Saturation in a sweep on file: which pixels had a tap at the ADC's full scale. The ADC
//! is the camera's (`adc.toml`, which `pptof simulate` writes beside a sweep from the
//! scene's `[sensor] adc_bits` and `black_level_dn`), so a 16-bit camera's pixels are not
//! all taken for saturated at the 12-bit board's full scale.

use super::CliError;
use crate::depth::Validity;
use crate::io::npy;
use std::path::Path;

/// The file beside a sweep that names its camera's ADC.
pub const ADC_FILE: &str = "adc.toml";

/// A camera's ADC: its depth and each tap's black level.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Adc {
    /// Bits per tap: full scale is 2^bits - 1 DN.
    pub adc_bits: u32,
    /// What one tap reads with no light, DN.
    pub black_level_dn: f64,
}

impl Adc {
    /// The PMD board's 12-bit taps with hw-sim's black level: what a sweep without
    /// `adc.toml` is taken to come from.
    pub const BOARD: Adc = Adc {
        adc_bits: 12,
        black_level_dn: 64.0,
    };

    /// A tap's headroom above black, DN: a tap less its black level at or above this is
    /// at full scale.
    pub fn tap_full_scale_dn(self) -> f64 {
        ((1u64 << self.adc_bits) - 1) as f64 - self.black_level_dn
    }

    /// The text of `adc.toml`.
    pub fn to_toml(self) -> String {
        format!(
            "# The camera's ADC (written by pptof simulate): pptof depth flags a pixel saturated\n\
             # where a tap reaches full scale, 2^adc_bits - 1 DN.\nadc_bits = {}\nblack_level_dn = {:?}\n",
            self.adc_bits, self.black_level_dn
        )
    }

    /// `DIR/adc.toml`, if there is one; a file that is there but wrong is an error naming it.
    pub fn beside(dir: &Path) -> Result<Option<Adc>, CliError> {
        let path = dir.join(ADC_FILE);
        if !path.exists() {
            return Ok(None);
        }
        let bad = |m: String| CliError::Input(format!("{}: {m}", path.display()));
        let text = std::fs::read_to_string(&path).map_err(|e| bad(e.to_string()))?;
        let adc: Adc = toml::from_str(&text).map_err(|e| bad(e.to_string()))?;
        if !(1..=16).contains(&adc.adc_bits) {
            return Err(bad(format!(
                "adc_bits = {}: allowed: 1 to 16",
                adc.adc_bits
            )));
        }
        if !(adc.black_level_dn.is_finite()
            && adc.black_level_dn >= 0.0
            && adc.tap_full_scale_dn() > 0.0)
        {
            return Err(bad(format!(
                "black_level_dn = {}: allowed: 0 up to the full scale, {} DN",
                adc.black_level_dn,
                (1u64 << adc.adc_bits) - 1
            )));
        }
        Ok(Some(adc))
    }
}

/// Pixels with a tap at full scale in any delay's sample: tap A less black is
/// (sum + diff) / 2, tap B (sum - diff) / 2, from the sweep's A - B and its A + B less
/// both taps' black levels (M x H x W each).
pub fn tap_mask(diff: &[f64], sum: &npy::Array, adc: &Adc) -> Vec<bool> {
    let pixels = sum.shape[1] * sum.shape[2];
    let full = adc.tap_full_scale_dn();
    let mut mask = vec![false; pixels];
    for (k, (&s, &d)) in sum.data.iter().zip(diff).enumerate() {
        if 0.5 * (s + d.abs()) >= full {
            mask[k % pixels] = true;
        }
    }
    mask
}

/// Pixels with any A + B sample at or above `level` (`pptof depth --saturation`).
pub fn sum_mask(sum: &npy::Array, level: f64) -> Vec<bool> {
    let pixels = sum.shape[1] * sum.shape[2];
    let mut mask = vec![false; pixels];
    for (k, &v) in sum.data.iter().enumerate() {
        if v >= level {
            mask[k % pixels] = true;
        }
    }
    mask
}

/// `pptof depth`'s saturation level (`--saturation`, else the ADC) and what it flagged, for
/// its JSON line; a frame where every
/// lit pixel is saturated is said on stderr too (the ADC named wrongly, or the exposure far
/// too long).
pub fn note(level: Option<f64>, adc: Option<Adc>, validity: &[u8]) -> serde_json::Value {
    let saturated = validity
        .iter()
        .filter(|&&c| c == Validity::Saturated as u8)
        .count();
    let lit = validity
        .iter()
        .filter(|&&c| c != Validity::NoLight as u8 && c != Validity::NotNeeded as u8)
        .count();
    let all = saturated > 0 && saturated == lit;
    let (level, from) = match (level, adc) {
        (Some(level), _) => (format!("A + B >= {level} DN"), "--saturation".to_string()),
        (None, Some(adc)) => (
            format!("a tap >= {} DN above black", adc.tap_full_scale_dn()),
            format!("{} ({} bits)", ADC_FILE, adc.adc_bits),
        ),
        (None, None) => (
            format!("a tap >= {} DN above black", Adc::BOARD.tap_full_scale_dn()),
            "the board's 12 bits (no adc.toml beside the sweep)".to_string(),
        ),
    };
    if all {
        eprintln!(
            "pptof: every lit pixel ({lit}) is saturated at {level}, from {from}: a camera \
             with a deeper ADC needs its adc.toml beside the sweep (or --saturation), else \
             the exposure is too long"
        );
    }
    serde_json::json!({
        "level": level,
        "from": from,
        "pixels": saturated,
        "all_lit_saturated": all,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn planes(sum: Vec<f64>) -> npy::Array {
        npy::Array {
            shape: vec![1, 1, sum.len()],
            dtype: npy::Dtype::F64,
            data: sum,
        }
    }

    #[test]
    fn a_tap_at_full_scale_is_saturated_at_the_camera_s_depth() {
        // Tap A less black = (S + |D|) / 2: 4031 is the 12-bit board's full scale above 64.
        let sum = planes(vec![8062.0, 4100.0, 4100.0, 40_000.0]);
        let diff = [0.0, 3962.0, 3960.0, 0.0];
        assert_eq!(
            tap_mask(&diff, &sum, &Adc::BOARD),
            [true, true, false, true]
        );
        let deep = Adc {
            adc_bits: 16,
            black_level_dn: 64.0,
        };
        assert_eq!(deep.tap_full_scale_dn(), 65_471.0);
        assert_eq!(tap_mask(&diff, &sum, &deep), [false; 4]);
        assert_eq!(sum_mask(&sum, 8062.0), [true, false, false, true]);
    }

    #[test]
    fn adc_files_round_trip_and_a_wrong_one_names_itself() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(Adc::beside(dir.path()).unwrap(), None);
        let deep = Adc {
            adc_bits: 16,
            black_level_dn: 64.0,
        };
        std::fs::write(dir.path().join(ADC_FILE), deep.to_toml()).unwrap();
        assert_eq!(Adc::beside(dir.path()).unwrap(), Some(deep));
        std::fs::write(
            dir.path().join(ADC_FILE),
            "adc_bits = 17\nblack_level_dn = 0.0\n",
        )
        .unwrap();
        let e = Adc::beside(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("adc.toml") && e.contains("allowed: 1 to 16"),
            "{e}"
        );
    }
}
