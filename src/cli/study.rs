//! `pptof study NAME --out DIR [--full] [--seed N]`.

use super::CliError;
use crate::study::{run as run_study, Size, STUDIES};
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The study (or `all`).
    name: String,
    #[arg(long)]
    out: PathBuf,
    /// The paper's sizes (40 realisations) instead of about a minute's worth.
    #[arg(long)]
    full: bool,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

pub fn run(a: Args) -> Result<(), CliError> {
    let size = if a.full { Size::Full } else { Size::Default };
    let names: Vec<&str> = if a.name == "all" {
        STUDIES.to_vec()
    } else if STUDIES.contains(&a.name.as_str()) {
        vec![a.name.as_str()]
    } else {
        return Err(CliError::Input(format!(
            "no study `{}`; allowed: {}, all",
            a.name,
            STUDIES.join(", ")
        )));
    };
    let start = std::time::Instant::now();
    let mut index = String::from("# pptof studies\n\n");
    for name in &names {
        let dir = if names.len() > 1 {
            a.out.join(name)
        } else {
            a.out.clone()
        };
        let t = std::time::Instant::now();
        let summary =
            run_study(name, &dir, size, a.seed).map_err(|e| CliError::Failed(e.to_string()))?;
        eprintln!(
            "pptof: study {name} done in {:.1} s -> {}",
            t.elapsed().as_secs_f64(),
            dir.display()
        );
        if names.len() > 1 {
            index.push_str(&format!("## [{name}]({name}/summary.md)\n\n"));
            for line in summary.lines().filter(|l| l.starts_with("- ![")) {
                let rel = line.replacen("](", &format!("]({name}/"), 1);
                index.push_str(&rel);
                index.push('\n');
            }
            index.push('\n');
        }
    }
    if names.len() > 1 {
        std::fs::write(a.out.join("index.md"), index)
            .map_err(|e| CliError::Failed(e.to_string()))?;
    }
    println!(
        "{{\"studies\": {}, \"seconds\": {:.1}}}",
        names.len(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
