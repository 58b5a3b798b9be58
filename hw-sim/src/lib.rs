//! hw-sim: the simulated world of pptof.
//!
//! The far side of every wire: the light sources (OpenVLC, LiFiMAX, oscilloscope captures),
//! the LED, the line-of-sight channel, the reference photodiode and threshold circuit, the
//! scene and the two-tap PMD pixels. SI units throughout; equation numbers refer to the
//! paper, Ahmed et al., "Pseudo-Passive Time-of-Flight Imaging". This crate knows nothing of the estimator or the
//! drivers in `pptof`.

pub mod bench;
pub mod camera;
pub mod channel;
pub mod correlation;
pub mod instruments;
pub mod led;
pub mod lifimax;
pub mod openvlc;
pub mod pixel;
pub mod primitives;
pub mod rrc;
pub mod scene;
pub mod scope_csv;
pub mod source;
pub mod threshold;
pub mod waveform;
pub mod world;
