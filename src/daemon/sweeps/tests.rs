use super::*;

#[test]
fn the_budget_refuses_a_sweep_that_cannot_fit_and_says_its_size() {
    let b = Budget {
        pixels: 640 * 240,
        in_flight: 4,
        raw_ring: 4,
        bytes: 1024 << 20,
    };
    let sweep = |n: usize| Sweep {
        name: format!("n{n}"),
        delays: (0..n as u32).map(|i| DelayPs(i * 10)).collect(),
        frames_per_delay: 1,
        exposure_us: 5000,
        repeat: 0,
        target: None,
        rolling: false,
    };
    // The calibration sweep (201 delays) fits the default 1 GB at 640 x 240.
    assert!(b.check(&sweep(201)).is_ok());
    let e = b.check(&sweep(5001)).unwrap_err();
    assert!(
        e.starts_with(
            "sweep `n5001`: 5001 delays x 153600 pixels x 8 bytes x 4 sweeps in flight = 23443 MB"
        ),
        "{e}"
    );
    assert!(e.contains("at most 218 delays here"), "{e}");
    assert!(b.check(&sweep(218)).is_ok() && b.check(&sweep(219)).is_err());
    // With a raw subscriber the ring's sweeps count too: the calibration sweep no longer
    // fits the default, the paper's 16 delays do.
    assert!(b.check_raw("m16", 16).is_ok());
    let e = b.check_raw("calibration", 201).unwrap_err();
    assert!(
        e.contains("201 delays x 153600 pixels x 8 bytes x (4 sweeps in flight + 4 held for raw subscribers) = 1885 MB")
            && e.contains("at most 109 delays with raw subscribers"),
        "{e}"
    );
    // A rolling sweep holds its window besides: 16 delays x 4 frames fit the default at
    // 640 x 240 (about 104 MB), 16 x 100 do not, and the refusal gives the numbers.
    let rolling = |k: usize| Sweep {
        frames_per_delay: k,
        rolling: true,
        ..sweep(16)
    };
    assert!(b.check(&rolling(4)).is_ok());
    let e = b.check(&rolling(100)).unwrap_err();
    assert!(
        e.starts_with(
            "sweep `n16`: rolling, a window of 16 delays x 100 frames x 153600 pixels = 2129 MB"
        ) && e.contains("memory_budget_mb = 1024 MB"),
        "{e}"
    );
}

/// `rolling = true` is read, for a block sweep's keys and a target's; anything but a
/// boolean is refused with the file and line.
#[test]
fn rolling_is_a_sweep_key() {
    let text = "[[sweep]]\nname = \"r\"\nscheme = \"uniform\"\ncount = 8\nwidth_ns = 9.0\n\
                frames_per_delay = 2\nrolling = true\n";
    let s = parse(text, Path::new("s.toml"), DEFAULT_MAX_PS).unwrap();
    assert!(s[0].rolling && s[0].frames_per_delay == 2);
    let e = parse(
        &text.replace("rolling = true", "rolling = \"yes\""),
        Path::new("s.toml"),
        DEFAULT_MAX_PS,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("s.toml") && e.contains("rolling"), "{e}");
    assert!(
        !parse(
            &text.replace("rolling = true\n", ""),
            Path::new("s.toml"),
            DEFAULT_MAX_PS
        )
        .unwrap()[0]
            .rolling
    );
}
use crate::device::delay::DEFAULT_MAX_PS;

const FILE: &str = r#"
[[sweep]]
name = "paper-m4"
scheme = "uniform"
count = 4
width_ns = 37.5

[[sweep]]
name = "ruler"
scheme = "sparse-ruler"
count = 8
start_ns = 1.0
width_ns = 23.0
frames_per_delay = 4

[[sweep]]
name = "by-hand"
scheme = "explicit"
delays_ns = [0.0, 10.0, 12.34]
repeat = 3
"#;

#[test]
fn sweeps_parse_and_map_onto_the_grid() {
    let s = parse(FILE, Path::new("s.toml"), DEFAULT_MAX_PS).unwrap();
    assert_eq!(s.len(), 3);
    assert_eq!(
        s[0].delays,
        vec![
            DelayPs(0),
            DelayPs(12_500),
            DelayPs(25_000),
            DelayPs(37_500)
        ]
    );
    // Marks {0, 1, 2, 11, 15, 18, 21, 23} over 23 ns from 1 ns.
    assert_eq!(
        s[1].delays.iter().map(|d| d.0).collect::<Vec<_>>(),
        vec![1000, 2000, 3000, 12000, 16000, 19000, 22000, 24000]
    );
    assert_eq!((s[1].frames_per_delay, s[1].exposure_us), (4, 5000));
    assert_eq!((s[2].delays[2], s[2].repeat), (DelayPs(12_340), 3));
}

/// A target sweep: parsed with its defaults, no delays until planned; each key checked
/// with file, line and what is allowed; target keys refused on other schemes.
#[test]
fn target_sweeps_parse_and_their_keys_are_checked() {
    let t =
        "[[sweep]]\nname = \"t\"\nscheme = \"target\"\ntarget_mm = 20\nrange_m = [0.24, 0.28]\n";
    let s = parse(t, Path::new("t.toml"), DEFAULT_MAX_PS).unwrap();
    assert!(s[0].delays.is_empty());
    assert_eq!(
        s[0].target,
        Some(Target {
            target_m: 0.02,
            quantile: Quantile::MAX,
            range_m: (0.24, 0.28),
            max_delays: 16,
            max_frames_per_delay: 100,
            min_spacing_ps: 200,
            replan_above: 1.25,
            keep_share: 0.95,
            exposure_us: None,
        })
    );
    // A target sweep that gives its exposure keeps it.
    let fixed = parse(
        &format!("{t}exposure_us = 2500\n"),
        Path::new("t.toml"),
        DEFAULT_MAX_PS,
    )
    .unwrap();
    assert_eq!(fixed[0].exposure_us, 2500);
    assert_eq!(fixed[0].target.as_ref().unwrap().exposure_us, Some(2500));
    let err = |text: String| {
        parse(&text, Path::new("t.toml"), DEFAULT_MAX_PS)
            .unwrap_err()
            .to_string()
    };
    let e = err(t.replace("target_mm = 20\n", ""));
    assert!(
        e.starts_with("t.toml:") && e.contains("`target_mm`: required"),
        "{e}"
    );
    let e = err(format!("{t}quantile = \"p95\"\n"));
    assert!(
        e.contains("t.toml:6") && e.contains("allowed: max, p99, median"),
        "{e}"
    );
    let e = err(format!("{t}confidence = 1.0\n"));
    assert!(
        e.contains("t.toml:6") && e.contains("`confidence`") && e.contains("below 1"),
        "{e}"
    );
    let e = err(format!("{t}quantile = \"p99\"\nconfidence = 0.95\n"));
    assert!(
        e.contains("t.toml:7") && e.contains("only with quantile = \"max\""),
        "{e}"
    );
    let c = parse(
        &format!("{t}confidence = 0.99\n"),
        Path::new("t.toml"),
        DEFAULT_MAX_PS,
    )
    .unwrap();
    assert_eq!(
        c[0].target.as_ref().unwrap().quantile,
        Quantile::Max { confidence: 0.99 }
    );
    let e = err(format!("{t}keep_share = 1.5\n"));
    assert!(
        e.contains("t.toml:6") && e.contains("`keep_share`") && e.contains("below 1"),
        "{e}"
    );
    let k = parse(
        &format!("{t}keep_share = 0.99\n"),
        Path::new("t.toml"),
        DEFAULT_MAX_PS,
    )
    .unwrap();
    assert_eq!(k[0].target.as_ref().unwrap().keep_share, 0.99);
    let e = err(t.replace("[0.24, 0.28]", "[0.28, 0.24]"));
    assert!(
        e.contains("t.toml:5") && e.contains("0 < near < far"),
        "{e}"
    );
    let e = err(format!("{t}count = 4\n"));
    assert!(
        e.contains("`count`") && e.contains("the planner chooses"),
        "{e}"
    );
    let e = err(format!("{t}max_delays = 3\n"));
    assert!(e.contains("allowed: 4 to 256"), "{e}");
    let e = err(FILE.replace("count = 8", "count = 8\ntarget_mm = 3"));
    assert!(
        e.contains("`target_mm`: allowed only with scheme = \"target\""),
        "{e}"
    );
}

#[test]
fn bad_sweeps_name_file_line_key_and_range() {
    // A table per sweep instead of the array of them: the error says how to write it.
    let e = parse(
        "[sweep.bad]\nname = \"bad\"\nscheme = \"uniform\"\n",
        Path::new("s.toml"),
        DEFAULT_MAX_PS,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.starts_with("s.toml: line 1") && e.contains("each sweep as a [[sweep]] table"),
        "{e}"
    );
    let e = parse(
        &FILE.replace("width_ns = 37.5", "width_ns = 60"),
        Path::new("s.toml"),
        DEFAULT_MAX_PS,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.starts_with("s.toml:6: sweep `paper-m4`: `width_ns`: 60; allowed: (0, 50] ns"),
        "{e}"
    );
    let e = parse(
        &FILE.replace("[0.0, 10.0, 12.34]", "[0.0, 10.0, 70]"),
        Path::new("s.toml"),
        DEFAULT_MAX_PS,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("s.toml:19") && e.contains("70 ns is beyond the delayer's 50 ns"),
        "{e}"
    );
    let e = parse(
        &FILE.replace("count = 8", "count = 8\nseed = 3"),
        Path::new("s.toml"),
        DEFAULT_MAX_PS,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("`seed`: allowed only with scheme = \"random\""),
        "{e}"
    );
    let e = parse(
        &FILE.replace("count = 4", "count = 4000"),
        Path::new("s.toml"),
        DEFAULT_MAX_PS,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("`count`: 4000; allowed: 2 to 1000"), "{e}");
    let e = parse(
        &FILE.replace("width_ns = 37.5", "width_ns = 0.02"),
        Path::new("s.toml"),
        DEFAULT_MAX_PS,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("collide"), "{e}");
    let e = parse(
        &FILE.replace("scheme = \"uniform\"", "scheme = \"chirp\""),
        Path::new("s.toml"),
        DEFAULT_MAX_PS,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("line 4") && e.contains("uniform") && e.contains("sparse-ruler"),
        "{e}"
    );
    let e = parse(
        &FILE.replace("name = \"ruler\"", "name = \"paper-m4\""),
        Path::new("s.toml"),
        DEFAULT_MAX_PS,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("unique"), "{e}");
    // Names too long or with control characters, shown escaped and cut.
    for name in ["x".repeat(400_000), "a\nINFO forged".to_string()] {
        let e = parse(
            &FILE.replace("name = \"ruler\"", &format!("name = {name:?}")),
            Path::new("s.toml"),
            DEFAULT_MAX_PS,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("at most 64 characters"), "{e}");
        assert!(!e.contains('\n') && e.len() < 400, "{e}");
    }
    // A delayer with a shorter range refuses what a 50 ns one takes.
    let e = parse(FILE, Path::new("s.toml"), 30_000)
        .unwrap_err()
        .to_string();
    assert!(e.contains("paper-m4") && e.contains("30 ns"), "{e}");
}

#[test]
fn the_shipped_sweeps_are_valid() {
    for entry in std::fs::read_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/config/sweeps")).unwrap() {
        let p = entry.unwrap().path();
        let s = load(&p, DEFAULT_MAX_PS).unwrap();
        assert!(!s.is_empty(), "{}", p.display());
    }
}
