//! The integration tests, one crate so the library and its dependencies are linked once:
//! one module per subject. Two suites stay crates of their own because each installs a
//! counting global allocator (`tests/stage_alloc.rs`, `tests/royale.rs`), and the real
//! bench's tests (`tests/hardware.rs`) build only with `--features hardware-tests`.
//!
//! Run one subject with its module path as the filter: `cargo test --release --test it
//! daemon::socket`.

mod bench;
mod common;

mod acquisition;
mod calibration;
mod cli;
mod confidence;
mod daemon;
mod depth_cli;
mod estimators;
mod fuzz_corpora;
mod golden_frames;
mod layout;
mod ml_crlb;
mod plan;
mod pmd_board;
mod psd;
mod pulsegen;
mod realtime;
mod study;
mod viewer;
