//! pptof: pseudo-passive time-of-flight imaging.
//!
//! The near side of every wire: delays on the delayer's grid, NPY files, and the `pptof`
//! command line. The simulated world it runs against lives in the `hw-sim` crate.

pub mod acquisition;
pub mod cli;
pub mod client;
pub mod daemon;
pub mod delay;
pub mod depth;
pub mod device;
pub mod export;
pub mod npy;
pub mod record;
pub mod stage;
pub mod stage_pool;
pub mod study;
pub mod sweeps;
pub mod wire;
