//! pptof: pseudo-passive time-of-flight imaging.
//!
//! The near side of every wire: the drivers of the bench's instruments, the acquisition,
//! the depth estimators, the depth stage, the daemon and its socket, the files, the
//! studies and the `pptof` command line. The simulated world it runs against lives in the
//! `hw-sim` crate; what it shares with it in `pptof-base`; the socket's protocol in
//! `pptof-protocol` and its client in `pptof-client`. ARCHITECTURE.md maps the folders and the order in which they may import
//! each other.

pub mod acquisition;
pub mod cli;
pub mod daemon;
pub mod depth;
pub mod device;
pub mod io;
pub mod stage;
pub mod study;
