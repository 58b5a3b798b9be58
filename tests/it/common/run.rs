//! Running the `pptof` binary from the integration tests, written once.

use std::process::{Command, Output};

/// `pptof ARGS`, run to completion: its status and output.
pub fn pptof(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(args)
        .output()
        .expect("run pptof")
}
