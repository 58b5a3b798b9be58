//! Files the tools exchange with the rest of a lab's software: NPY arrays (numpy's own
//! format), 16-bit depth PNGs, PLY point clouds, and recordings of raw sweeps.
//!
//! **Imports:** `npy`, `depth_png` and `ply` are formats and import nothing of this crate
//! but `whole` (files written beside their name and renamed once complete);
//! `recording` stores the stage's setup and raw sweeps in the socket's wire format, so it
//! may import `acquisition` and `stage` (and the protocol crate's wire format), and nothing
//! above them.

pub mod depth_png;
pub mod npy;
pub mod ply;
pub mod recording;
pub mod whole;
