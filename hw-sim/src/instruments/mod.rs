//! Simulated instruments: each answers with the same bytes as the real one, behind the same
//! kind of transport (a serial line for the delayer and the GPIB controller).

pub mod hp8112a;
pub mod pmd_board;
pub mod prologix;
pub mod psd;
pub mod pty;
