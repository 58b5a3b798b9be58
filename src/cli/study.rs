//! `pptof study NAME --out DIR [--full] [--seed N]`.

use super::CliError;
use crate::study::{run as run_study, Size, STUDIES};
use std::path::{Path, PathBuf};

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
        run_study(name, &dir, size, a.seed).map_err(|e| CliError::Failed(e.to_string()))?;
        eprintln!(
            "pptof: study {name} done in {:.1} s -> {}",
            t.elapsed().as_secs_f64(),
            dir.display()
        );
        if names.len() > 1 {
            index.push_str(&index_entry(name, &dir).map_err(|e| CliError::Failed(e.to_string()))?);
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

/// A study's part of `index.md`: its summary and every PNG in its folder, by name.
fn index_entry(name: &str, dir: &Path) -> std::io::Result<String> {
    let mut pngs: Vec<String> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|f| f.ends_with(".png"))
        .collect();
    pngs.sort();
    let mut s = format!("## [{name}]({name}/summary.md)\n\n");
    for f in pngs {
        s.push_str(&format!("- ![{f}]({name}/{f})\n"));
    }
    s.push('\n');
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_index_lists_every_image_of_a_study() {
        let dir = tempfile::tempdir().unwrap();
        for f in ["b.png", "a.png", "table.csv", "summary.md"] {
            std::fs::write(dir.path().join(f), b"x").unwrap();
        }
        let entry = index_entry("scene", dir.path()).unwrap();
        assert_eq!(
            entry,
            "## [scene](scene/summary.md)\n\n- ![a.png](scene/a.png)\n- ![b.png](scene/b.png)\n\n"
        );
    }
}
