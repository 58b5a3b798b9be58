//! Drivers for the bench instruments: one module per instrument, each with its protocol
//! (pure encode / decode), its transport and its driver logic.

pub mod delay;
pub mod pmd;
pub mod prologix;
pub mod psd;
pub mod pulsegen;
pub mod royale;
pub mod serial;
