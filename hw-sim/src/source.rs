//! The light source of a scene: OpenVLC, LiFiMAX or an oscilloscope capture.

use crate::lifimax::LiFiMax;
use crate::openvlc::OpenVlc;
use crate::scene::{SceneError, SourceConfig, SourceKind};
use crate::waveform::Waveform;
use std::path::{Path, PathBuf};

/// A configured light source.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    OpenVlc(OpenVlc),
    LiFiMax(LiFiMax),
    /// A capture file (CSV of time and volts), optionally low-passed by an LED.
    Capture {
        path: PathBuf,
        led_tau_s: Option<f64>,
    },
}

impl Source {
    /// The source a scene's `[source]` table describes; relative capture paths are taken
    /// from `base_dir`.
    pub fn from_config(cfg: &SourceConfig, base_dir: &Path) -> Source {
        match cfg.kind {
            SourceKind::Openvlc => {
                let d = OpenVlc::default();
                Source::OpenVlc(OpenVlc {
                    bit_rate_hz: cfg.bit_rate_hz.unwrap_or(d.bit_rate_hz),
                    samples_per_bit: cfg.samples_per_bit.unwrap_or(d.samples_per_bit),
                    bits: cfg.bits.unwrap_or(d.bits),
                    led_tau_s: cfg.led_tau_s.unwrap_or(d.led_tau_s),
                    seed: cfg.seed,
                })
            }
            SourceKind::Lifimax => {
                let d = LiFiMax::default();
                Source::LiFiMax(LiFiMax {
                    symbol_rate_hz: cfg.symbol_rate_hz.unwrap_or(d.symbol_rate_hz),
                    carrier_hz: cfg.carrier_hz.unwrap_or(d.carrier_hz),
                    rolloff: cfg.rolloff.unwrap_or(d.rolloff),
                    qam_order: cfg.qam_order.unwrap_or(d.qam_order),
                    samples_per_symbol: cfg.samples_per_symbol.unwrap_or(d.samples_per_symbol),
                    symbols: cfg.symbols.unwrap_or(d.symbols),
                    modulation_index: cfg.modulation_index.unwrap_or(d.modulation_index),
                    led_tau_s: cfg.led_tau_s.unwrap_or(d.led_tau_s),
                    seed: cfg.seed,
                    ..d
                })
            }
            SourceKind::Csv => Source::Capture {
                path: base_dir.join(cfg.path.as_deref().unwrap_or(Path::new(""))),
                led_tau_s: cfg.led_tau_s,
            },
        }
    }

    /// The emitted light, unit mean, one period.
    pub fn light(&self) -> Result<Waveform, SceneError> {
        Ok(match self {
            Source::OpenVlc(s) => s.light(),
            Source::LiFiMax(s) => s.light(),
            Source::Capture { path, led_tau_s } => {
                let mut w = crate::scope_csv::load(path)?;
                if let Some(tau) = led_tau_s {
                    w.samples = crate::led::Led::new(*tau).filter_periodic(&w.samples, w.dt);
                    w.normalise();
                }
                w
            }
        })
    }

    /// A lag window that holds the correlation's main lobe with margin, seconds (full width).
    pub fn default_window(&self) -> f64 {
        match self {
            // Manchester main lobe: zero crossings near +-T/3 (about +-333 ns at 1 Mbit/s).
            Source::OpenVlc(s) => 1.2 / s.bit_rate_hz,
            // CAP: the central carrier lobe is about a carrier period; show a few symbols.
            Source::LiFiMax(s) => 5.0 / s.symbol_rate_hz,
            Source::Capture { .. } => 1e-6,
        }
    }

    /// The default wavelength of the lamp, metres.
    pub fn wavelength(&self) -> f64 {
        match self {
            Source::LiFiMax(_) => 850e-9,
            _ => 550e-9,
        }
    }
}
