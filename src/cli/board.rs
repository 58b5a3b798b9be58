//! `pptof board --list`: the PMD boards on the USB bus.

use super::CliError;
use crate::device::pmd::usb::{context, list, KNOWN_IDS};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// List the boards found (none is a normal answer).
    #[arg(long)]
    list: bool,
}

pub fn run(a: Args) -> Result<(), CliError> {
    if !a.list {
        return Err(CliError::Input("nothing to do: pptof board --list".into()));
    }
    let ctx = context().map_err(|e| CliError::Failed(e.to_string()))?;
    let found = list(&ctx, &KNOWN_IDS).map_err(|e| CliError::Failed(e.to_string()))?;
    if found.is_empty() {
        println!(
            "no PMD board found (looked for {})",
            KNOWN_IDS
                .iter()
                .map(|i| format!("{:04x}:{:04x}", i.0, i.1))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    for b in found {
        println!("{:04x}:{:04x} {} at {}", b.vid, b.pid, b.name, b.node());
    }
    Ok(())
}
