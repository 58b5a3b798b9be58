//! Drivers for the bench instruments: one module per instrument, each with its protocol
//! (pure encode / decode), its transport and its driver logic.
//!
//! **Imports:** the formats below it (`io::whole`, `io::npy`) and `pptof-base`; the simulator only in
//! `pmd::sim` (the simulated board's link), never in a driver.

pub mod delay;
pub mod pmd;
pub mod prologix;
pub mod psd;
pub mod pulsegen;
pub mod royale;
pub mod serial;
