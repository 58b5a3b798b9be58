//! The studies: each runs at a tiny size with its documented columns; `rmse` at its default
//! size holds the bound; `stability` has no row that is neither within bound nor flagged;
//! the PNGs decode, have the documented size and show every series they were given, with
//! the legend below the data.

use pptof::study::{run, Size, STUDIES};
use std::path::Path;

fn columns(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .next()
        .unwrap()
        .split(',')
        .map(String::from)
        .collect()
}

fn rows(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .skip(1)
        .map(|l| {
            // Split on commas outside quotes.
            let mut out = vec![String::new()];
            let mut quoted = false;
            for c in l.chars() {
                match c {
                    '"' => quoted = !quoted,
                    ',' if !quoted => out.push(String::new()),
                    c => out.last_mut().unwrap().push(c),
                }
            }
            out
        })
        .collect()
}

fn check_pngs(dir: &Path) -> usize {
    let mut n = 0;
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "png") {
            let img = image::open(&p).unwrap();
            assert_eq!(
                (img.width(), img.height()),
                pptof::study::output::PLOT_SIZE,
                "{}",
                p.display()
            );
            n += 1;
        }
    }
    n
}

#[test]
fn every_study_runs_tiny_with_its_documented_columns_and_pngs() {
    let dir = tempfile::tempdir().unwrap();
    let expect: &[(&str, &str, &[&str])] = &[
        ("rmse", "rmse.csv", &pptof::study::rmse::COLUMNS),
        (
            "parametric",
            "parametric.csv",
            &pptof::study::parametric::COLUMNS,
        ),
        ("scene", "scene.csv", &pptof::study::scene::COLUMNS),
        ("runtime", "runtime.csv", &pptof::study::runtime::COLUMNS),
        (
            "stability",
            "stability.csv",
            &pptof::study::stability::COLUMNS,
        ),
        ("snr", "snr.csv", &pptof::study::snr::COLUMNS),
        ("link", "link.csv", &pptof::study::link::COLUMNS),
        ("plan", "plan.csv", &pptof::study::plan::COLUMNS),
    ];
    assert_eq!(expect.len(), STUDIES.len());
    for (name, csv, cols) in expect {
        let out = dir.path().join(name);
        let summary = run(name, &out, Size::Tiny, 3).unwrap();
        assert!(summary.starts_with("# "), "{name}");
        assert_eq!(
            columns(&out.join(csv)),
            cols.iter().map(|c| c.to_string()).collect::<Vec<_>>(),
            "{name}"
        );
        assert!(!rows(&out.join(csv)).is_empty(), "{name} has rows");
        assert!(out.join("summary.md").exists());
        let pngs = check_pngs(&out);
        assert!(pngs > 0 || *name == "stability", "{name} draws plots");
        check_series_show(&out);
    }
}

/// Every series of every line and box plot the study drew under `dir` shows: its colour
/// among the pixels of the data area, and (if labelled) again in the legend panel below
/// it, which is where the legend is and the data is not.
fn check_series_show(dir: &Path) {
    let drawn = pptof::study::output::drawn_under(dir);
    for d in &drawn {
        let img = image::open(&d.path).unwrap().to_rgb8();
        let has = |c: [u8; 3], rows: std::ops::Range<u32>| {
            rows.into_iter()
                .any(|y| (0..img.width()).any(|x| img.get_pixel(x, y).0 == c))
        };
        for (label, c) in &d.series {
            assert!(
                has(*c, 0..d.data_rows),
                "{}: series {label:?} ({c:?}) is not drawn",
                d.path.display()
            );
            if !label.is_empty() {
                assert!(
                    has(*c, d.data_rows..img.height()),
                    "{}: series {label:?} has no legend entry below the data",
                    d.path.display()
                );
            }
        }
    }
}

#[test]
fn rmse_at_default_size_sits_at_the_bound_and_the_paper_rows_reach_machine_precision() {
    let dir = tempfile::tempdir().unwrap();
    run("rmse", dir.path(), Size::Default, 1).unwrap();
    let rows = rows(&dir.path().join("rmse.csv"));
    let f = |r: &Vec<String>, i: usize| r[i].parse::<f64>().unwrap();
    let mut checked = 0;
    for r in &rows {
        let (estimator, snr, rmse, crlb) = (&r[1], f(r, 4), f(r, 5), f(r, 10));
        // Above every breakdown (docs/depth.md: below 20 dB in these windows).
        if estimator == "ml" && snr >= 20.0 {
            assert!(rmse <= 1.2 * crlb, "{r:?}");
            checked += 1;
        }
    }
    assert_eq!(checked, 2 * 3 * 3 * 9);
    // The paper's own setting with samples spanning the pulse uniformly: exact on the grid.
    let exact = rows.iter().filter(|r| {
        r[0] == "lifimax" && r[1] == "paper" && r[2] == "16" && r[3] == "uniform" && f(r, 4) >= 60.0
    });
    for r in exact {
        assert_eq!(f(r, 5), 0.0, "{r:?}");
    }
}

#[test]
fn stability_has_no_row_that_is_neither_within_bound_nor_flagged() {
    let dir = tempfile::tempdir().unwrap();
    run("stability", dir.path(), Size::Default, 1).unwrap();
    let rows = rows(&dir.path().join("stability.csv"));
    assert!(rows.len() > 20);
    for r in &rows {
        assert_eq!(r[6], "true", "{r:?}");
    }
}

/// A study draws its progress bar on a terminal (util-linux's `script` gives it one) and
/// nothing of the kind when stderr is a pipe, where the one line per study stays.
#[test]
fn progress_bars_are_drawn_on_a_terminal_only() {
    let dir = tempfile::tempdir().unwrap();
    let cmd = format!(
        "{} study parametric --out {}",
        env!("CARGO_BIN_EXE_pptof"),
        dir.path().join("tty").display()
    );
    let o = std::process::Command::new("script")
        .args(["-qec", &cmd, "/dev/null"])
        .output()
        .expect("script(1), from util-linux");
    let tty = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{tty}");
    assert!(tty.contains("parametric [") && tty.contains("6/6"), "{tty}");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(["study", "parametric", "--out"])
        .arg(dir.path().join("pipe"))
        .output()
        .unwrap();
    let piped = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{piped}");
    assert!(
        !piped.contains("parametric [") && piped.contains("study parametric done"),
        "{piped}"
    );
}
