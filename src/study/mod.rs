//! `pptof study`: the paper's results reproduced, error against run time, and the extreme
//! cases. Each study writes CSV tables, PNG plots and a summary.md into its folder, is
//! seeded, and runs in about a minute by default (`--full`: the paper's sizes).
//!
//! **Imports:** the daemon's layer and those below it, `pptof-base`, and the simulator (the
//! studies run on the simulated world).

pub mod common;
pub mod link;
pub mod output;
pub mod parametric;
pub mod plan;
pub mod population;
pub mod progress;
pub mod rmse;
pub mod runtime;
pub mod scene;
pub mod snr;
pub mod stability;

use std::path::Path;

/// How big a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Size {
    /// For tests: seconds.
    Tiny,
    /// About a minute.
    Default,
    /// The paper's sizes (40 realisations).
    Full,
}

/// The studies, by name.
pub const STUDIES: [&str; 8] = [
    "rmse",
    "snr",
    "parametric",
    "link",
    "scene",
    "runtime",
    "stability",
    "plan",
];

/// Run study `name` into `out`; returns the summary it wrote.
pub fn run(name: &str, out: &Path, size: Size, seed: u64) -> Result<String, output::OutputError> {
    std::fs::create_dir_all(out).map_err(|e| output::OutputError {
        path: out.to_owned(),
        detail: e.to_string(),
    })?;
    let summary = match name {
        "rmse" => rmse::run(out, size, seed)?,
        "parametric" => parametric::run(out, size, seed)?,
        "snr" => snr::run(out, size, seed)?,
        "link" => link::run(out, size, seed)?,
        "plan" => plan::run(out, size, seed)?,
        "scene" => scene::run(out, size, seed)?,
        "runtime" => runtime::run(out, size, seed)?,
        "stability" => stability::run(out, size, seed)?,
        _ => unreachable!("checked by the caller"),
    };
    let path = out.join("summary.md");
    std::fs::write(&path, &summary).map_err(|e| output::OutputError {
        path,
        detail: e.to_string(),
    })?;
    Ok(summary)
}
