//! `pptof board --list`: the PMD boards on the USB bus; `pptof board --royale`: the cameras
//! pmd's Royale SDK sees, with their access level and use cases.

use super::CliError;
use crate::device::pmd::usb::{context, list, KNOWN_IDS};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// List the boards found (none is a normal answer).
    #[arg(long)]
    list: bool,
    /// Ask pmd's Royale SDK instead of the USB bus: its cameras and access levels.
    #[arg(long)]
    royale: bool,
    /// With --royale: each camera's use cases too (the name `[royale] use_case` takes).
    #[arg(long, requires = "royale")]
    list_use_cases: bool,
    /// With --royale: the libroyale.so to load (default: the SDK's usual places); also
    /// spelled --royale-library, as `pptof doctor` names it.
    #[arg(long, visible_alias = "royale-library", requires = "royale")]
    library: Option<std::path::PathBuf>,
    /// With --royale: Royale's activation code (access level 2 and up); the environment
    /// variable PPTOF_ROYALE_CODE keeps it off the command line.
    #[arg(
        long,
        requires = "royale",
        env = "PPTOF_ROYALE_CODE",
        hide_env_values = true
    )]
    activation_code: Option<String>,
}

pub fn run(a: Args) -> Result<(), CliError> {
    if a.royale {
        return royale(&a);
    }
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

fn royale(a: &Args) -> Result<(), CliError> {
    let library = crate::device::royale::library_path(a.library.as_deref());
    let found = crate::device::royale::survey(&library, a.activation_code.as_deref())
        .map_err(|e| CliError::Failed(e.to_string()))?;
    if found.is_empty() {
        println!("no camera: Royale ({}) lists none", library.display());
    }
    for f in found {
        println!("{} (access level {})", f.id, f.access_level);
        if a.list_use_cases {
            for u in f.use_cases {
                println!("  {u}");
            }
        }
    }
    Ok(())
}
