//! `pptof psd`: talk to the picosecond delayer for lab debugging.

use super::CliError;
use crate::device::delay::DelayPs;
use crate::device::psd::{Psd, BAUD};
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Serial port of the delayer (e.g. /dev/pptof-psd).
    #[arg(long)]
    port: PathBuf,
    #[arg(long, default_value_t = BAUD)]
    baud: u32,
    #[command(subcommand)]
    action: Action,
}

#[derive(Debug, clap::Subcommand)]
enum Action {
    /// Print the delay the unit holds, ps.
    Get,
    /// Set a delay (12.34, 12.34ns or 12340ps) and print the acknowledged value, ps.
    Set { delay: String },
}

pub fn run(a: Args) -> Result<(), CliError> {
    // Parse before touching the unit; the unit's own maximum is checked once it is read.
    let wanted = match &a.action {
        Action::Set { delay } => {
            Some(DelayPs::parse(delay, u32::MAX).map_err(|e| CliError::Input(e.to_string()))?)
        }
        Action::Get => None,
    };
    let mut psd = Psd::open(&a.port, a.baud).map_err(|e| CliError::Failed(e.to_string()))?;
    let held = match wanted {
        Some(d) => psd.set_delay(d),
        None => psd.delay(),
    }
    .map_err(|e| CliError::Failed(e.to_string()))?;
    println!("{}", held.0);
    Ok(())
}
