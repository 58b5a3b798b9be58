//! pptof-base: the bottom layer, shared by the simulated world (`hw-sim`) and the camera
//! software (`pptof`) and importing neither.
//!
//! Only what both sides need and what has one right form: physical constants (SI units),
//! the seeded generator whose stream names a simulated world and a test's noise, points
//! and directions in metres, a camera's calibrated lens (plumb-bob), and where a key sits in a TOML file's text (every config and
//! scene error names its line). A protocol two sides speak is not shared here: each side
//! implements its own end and agreement is tested.

pub mod geometry;
pub mod lens;
pub mod rng;
pub mod toml_lines;
pub mod units;
