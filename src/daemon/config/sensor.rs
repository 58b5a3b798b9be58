//! `[sensor]`: the sensor's noise model, from its keys or from the file `pptof calibrate
//! noise` wrote.

use super::{Check, ConfigError};
use crate::depth::noise::SensorNoise;
use serde::Deserialize;
use std::path::PathBuf;

/// Where each pixel's noise level comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseMode {
    /// The sensor model from each pixel's A + B.
    Model,
    /// Each pixel's fit residual (M - 3 degrees of freedom).
    Residual,
}

/// `[sensor]`: the noise model behind detection and the CRLB (`crate::depth::noise`).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorSection {
    pub noise: NoiseMode,
    /// A model `pptof calibrate noise` measured; its keys replace the four below.
    pub file: Option<PathBuf>,
    /// Conversion gain, electrons per DN.
    pub electrons_per_dn: f64,
    /// Read noise of one tap, electrons RMS.
    pub read_noise_e: f64,
    /// A + B with no light, DN (the two taps' black levels).
    pub dark_offset_dn: f64,
    /// Whether the taps are whole DN.
    pub quantized: bool,
    /// Bits of the taps' ADC: a tap at 2^adc_bits - 1 is saturated (the PMD board's and
    /// the simulated cameras' taps are 12-bit).
    pub adc_bits: u32,
}

impl Default for SensorSection {
    fn default() -> Self {
        let d = SensorNoise::default();
        SensorSection {
            noise: NoiseMode::Model,
            file: None,
            electrons_per_dn: d.electrons_per_dn,
            read_noise_e: d.read_noise_e,
            dark_offset_dn: d.dark_offset_dn,
            quantized: d.quantized,
            adc_bits: 12,
        }
    }
}

impl SensorSection {
    /// A tap's full scale, DN.
    pub fn tap_full_scale(&self) -> u16 {
        ((1u32 << self.adc_bits.clamp(1, 16)) - 1) as u16
    }

    /// The model the keys describe (the file's is read by [`super::Config::parse`]).
    pub fn keys_model(&self) -> SensorNoise {
        SensorNoise {
            electrons_per_dn: self.electrons_per_dn,
            read_noise_e: self.read_noise_e,
            dark_offset_dn: self.dark_offset_dn,
            quantized: self.quantized,
        }
    }
}

impl Check<'_> {
    /// `[sensor]`'s keys within their ranges (its file is read by [`super::Config::parse`]).
    pub(super) fn sensor(&self, s: &SensorSection) -> Result<(), ConfigError> {
        self.range("sensor", "adc_bits", s.adc_bits, 1, 16)?;
        if let Err(e) = s.keys_model().check() {
            return Err(self.fail("sensor", e.key, e.value.to_string(), e.allowed));
        }
        Ok(())
    }
}
