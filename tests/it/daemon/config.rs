//! Config files: a bad value in each section named with file, line and what is allowed; the
//! shipped configs use only known keys.

use super::*;

#[test]
fn a_bad_value_in_each_section_names_file_line_and_allowed() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read_to_string(bench_files(dir.path(), "")).unwrap();
    // (table, the line added or put in place of `replaces`, key, allowed)
    let cases = [
        (
            "[daemon]",
            "max_clients = 0",
            None,
            "max_clients",
            "1 to 1024",
        ),
        (
            "[camera]",
            "frame_rate_hz = 100.0",
            None,
            "frame_rate_hz",
            "0.1 to 60",
        ),
        (
            "[camera]",
            "backend = \"gige\"",
            Some("backend = \"sim\""),
            "backend",
            "`sim`, `usb`",
        ),
        ("[delayer]", "baud = 12345", None, "baud", "115200"),
        (
            "[threshold]",
            "threshold_v = 2.0",
            None,
            "threshold_v",
            "-1.5 to 1.5",
        ),
        (
            "[scene]",
            "file = \"missing.toml\"",
            Some("file = \"scene.toml\""),
            "file",
            "an existing file",
        ),
        (
            "[calibration]",
            "depth_offset_m = 1e9",
            None,
            "depth_offset_m",
            "-100 to 100",
        ),
        (
            "[sweeps]",
            "min_period_ms = -1",
            None,
            "min_period_ms",
            "u64",
        ),
        (
            "[depth]",
            "estimator = \"magic\"",
            None,
            "estimator",
            "`ml` or `paper`",
        ),
        (
            "[depth]",
            "steady_light = \"sometimes\"",
            None,
            "steady_light",
            "`test` or `off`",
        ),
        (
            "[depth]",
            "multipath = \"always\"",
            None,
            "multipath",
            "`off` or `bound`",
        ),
        (
            "[depth]",
            "multipath_rate = 0.7",
            None,
            "multipath_rate",
            "above 0 and below 0.5",
        ),
        ("[sim]", "seeed = 1", None, "seeed", "seed"),
    ];
    for (table, line, replaces, key, allowed) in cases {
        let text = match replaces {
            Some(old) => good.replacen(old, line, 1),
            None if good.contains(table) => good.replacen(table, &format!("{table}\n{line}"), 1),
            None => format!("{good}\n{table}\n{line}\n"),
        };
        let path = dir.path().join("bad.toml");
        std::fs::write(&path, &text).unwrap();
        let want_line = text.lines().position(|l| l == line).unwrap() + 1;
        let e = Config::load(&path).unwrap_err().to_string();
        assert!(e.contains(&path.display().to_string()), "{table}: {e}");
        assert!(
            e.contains(&format!(":{want_line}:")) || e.contains(&format!("line {want_line}")),
            "{table} line {want_line}: {e}"
        );
        assert!(e.contains(key) && e.contains(allowed), "{table}: {e}");
    }
    // The binary says the same and exits 2.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pptofd"))
        .arg("--check-config")
        .arg(dir.path().join("bad.toml"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("seeed"));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pptofd"))
        .arg("--check-config")
        .arg(dir.path().join("pptofd.toml"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn the_shipped_configs_use_only_known_keys() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // The simulated bench's config is complete as shipped.
    let sim = Config::load(&root.join("config/sim.toml")).unwrap();
    assert_eq!(sim.camera.backend, pptof::daemon::config::Backend::Sim);
    // The real bench's needs its calibrated reference, which only a lab has: every other
    // key is known and in range.
    let printed = std::process::Command::new(env!("CARGO_BIN_EXE_pptofd"))
        .arg("--print-default-config")
        .output()
        .unwrap();
    assert!(printed.status.success());
    let text = String::from_utf8(printed.stdout).unwrap();
    assert_eq!(
        text,
        std::fs::read_to_string(root.join("config/pptofd.toml")).unwrap()
    );
    let e = Config::parse(&text, &root.join("config/pptofd.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("[calibration] reference") && e.contains("an existing file"),
        "{e}"
    );
    let with_ref = text
        .replace(
            "reference = \"/var/lib/pptof/reference.npy\"",
            "reference = \"scenes/boehler-25cm.toml\"",
        )
        .replace(
            "file = \"/var/lib/pptof/noise.toml\"",
            "file = \"scenes/noise-not-measured-yet.toml\"",
        );
    let cfg = Config::parse(&with_ref, &root.join("config/pptofd.toml")).unwrap();
    // The noise model not measured yet: the keys' until `pptof calibrate noise --live`.
    assert_eq!(cfg.noise_model, Some(cfg.sensor.keys_model()));
    assert_eq!(cfg.socket_mode(), 0o660);
    assert_eq!(cfg.daemon.socket_group, "pptof");
}

/// `pptofd --check-config` on the small bench's config edited by `edit`: exit code, stderr.
fn check_config(edit: impl Fn(String) -> String) -> (Option<i32>, String) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = bench_files(dir.path(), "");
    let text = edit(std::fs::read_to_string(&cfg).unwrap());
    std::fs::write(&cfg, text).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pptofd"))
        .arg("--check-config")
        .arg(&cfg)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn check_config_checks_what_a_start_would() {
    // A socket path no Unix socket can take.
    let (code, err) = check_config(|t| {
        let long = format!("/tmp/{}.sock", "s".repeat(5000));
        let line = t
            .lines()
            .find(|l| l.starts_with("socket = "))
            .unwrap()
            .to_string();
        t.replace(&line, &format!("socket = \"{long}\""))
    });
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("[daemon] socket") && err.contains("at most 107 bytes"),
        "{err}"
    );
    // A start sweep the sweeps file does not have: its line and the sweeps there are.
    let (code, err) = check_config(|t| t.replace("start = \"small-16\"", "start = \"nope\""));
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("[sweeps] start") && err.contains("\"nope\"") && err.contains("small-8"),
        "{err}"
    );
    // A group this machine does not have.
    let (code, err) = check_config(|t| {
        t.replace(
            "socket_group = \"\"",
            "socket_group = \"no-such-group-pptof\"",
        )
    });
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("[daemon] socket_group") && err.contains("groupadd"),
        "{err}"
    );
    // The config as it is passes.
    let (code, err) = check_config(|t| t);
    assert_eq!(code, Some(0), "{err}");
}

/// The shipped simulated bench's config (its scene at the small bench's size, so that a
/// start takes a fraction of a second) in `dir`, serving on a socket there; the config's
/// path.
fn shipped_sim(dir: &Path) -> std::path::PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
    std::fs::create_dir_all(dir.join("scenes")).unwrap();
    std::fs::create_dir_all(dir.join("sweeps")).unwrap();
    let scene = std::fs::read_to_string(root.join("scenes/lifimax-25cm.toml")).unwrap();
    std::fs::write(
        dir.join("scenes/lifimax-25cm.toml"),
        bench::small_scene(&scene),
    )
    .unwrap();
    std::fs::copy(
        root.join("sweeps/paper.toml"),
        dir.join("sweeps/paper.toml"),
    )
    .unwrap();
    let text = std::fs::read_to_string(root.join("sim.toml"))
        .unwrap()
        .replace(
            "socket = \"/tmp/pptof-sim.sock\"",
            &format!("socket = \"{}\"", dir.join("pptof.sock").display()),
        );
    // The simulated world's own curve as a calibrated reference (bench::write_reference).
    bench::write_reference(&bench::small_scene(&scene), &dir.join("ref.npy"));
    let path = dir.join("sim.toml");
    std::fs::write(
        &path,
        format!("{text}\n[calibration]\nreference = \"ref.npy\"\n"),
    )
    .unwrap();
    path
}

/// `pptofd --check-config` refuses what a start refuses and passes what starts: the shipped
/// simulated bench's config with a handful of mutants per section (and in the files it
/// names), each checked and then started in process; the verdicts agree, and where both
/// refuse, the words are the same.
#[test]
fn check_config_and_start_agree_over_mutants_of_the_shipped_config() {
    type Mutant = (&'static str, &'static str, Box<dyn Fn(&Path)>);
    let edit = |file: &'static str, from: &'static str, to: &'static str| -> Box<dyn Fn(&Path)> {
        Box::new(move |dir: &Path| {
            let p = dir.join(file);
            let t = std::fs::read_to_string(&p).unwrap();
            assert!(t.contains(from), "{file} has {from:?}");
            std::fs::write(&p, t.replacen(from, to, 1)).unwrap();
        })
    };
    let write = |file: &'static str, text: &'static str| -> Box<dyn Fn(&Path)> {
        Box::new(move |dir: &Path| std::fs::write(dir.join(file), text).unwrap())
    };
    let mutants: Vec<Mutant> = vec![
        ("as shipped", "", Box::new(|_: &Path| {})),
        (
            "daemon",
            "a group nobody has",
            edit(
                "sim.toml",
                "socket_group = \"\"",
                "socket_group = \"no-such-group-pptof\"",
            ),
        ),
        (
            "daemon",
            "a budget the start sweep exceeds at the scene's own size",
            Box::new(|dir: &Path| {
                let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
                std::fs::copy(
                    root.join("scenes/lifimax-25cm.toml"),
                    dir.join("scenes/lifimax-25cm.toml"),
                )
                .unwrap();
                let p = dir.join("sim.toml");
                let t = std::fs::read_to_string(&p).unwrap();
                std::fs::write(
                    &p,
                    t.replace(
                        "socket_group = \"\"",
                        "socket_group = \"\"\nmemory_budget_mb = 16",
                    ),
                )
                .unwrap();
            }),
        ),
        (
            "daemon",
            "a roomy budget",
            edit(
                "sim.toml",
                "socket_group = \"\"",
                "socket_group = \"\"\nmemory_budget_mb = 4096",
            ),
        ),
        (
            "camera",
            "a slower camera",
            edit("sim.toml", "frame_rate_hz = 5.0", "frame_rate_hz = 2.0"),
        ),
        (
            "camera",
            "an exposure too long",
            edit("sim.toml", "exposure_us = 5000", "exposure_us = 60000"),
        ),
        (
            "scene",
            "no such scene",
            edit("sim.toml", "scenes/lifimax-25cm.toml", "scenes/none.toml"),
        ),
        (
            "scene",
            "a garbage scene",
            write("scenes/lifimax-25cm.toml", "garbage [[["),
        ),
        (
            "scene",
            "a scene too wide for the board",
            edit("scenes/lifimax-25cm.toml", "width = 80", "width = 8192"),
        ),
        (
            "scene",
            "a scene with a zero width",
            edit("scenes/lifimax-25cm.toml", "width = 80", "width = 0"),
        ),
        (
            "scene",
            "a 16-bit scene ADC on the 12-bit simulated board",
            edit(
                "scenes/lifimax-25cm.toml",
                "quantize = true",
                "quantize = true\nadc_bits = 16",
            ),
        ),
        (
            "scene",
            "a scene with an unknown key",
            edit(
                "scenes/lifimax-25cm.toml",
                "width = 80",
                "width = 80\nwidht = 81",
            ),
        ),
        (
            "sweeps",
            "an unknown start sweep",
            edit("sim.toml", "start = \"lifimax-m16\"", "start = \"nope\""),
        ),
        (
            "sweeps",
            "a start sweep outside the depth range",
            edit(
                "sim.toml",
                "start = \"lifimax-m16\"",
                "start = \"openvlc-m4\"",
            ),
        ),
        (
            "sweeps",
            "another start sweep",
            edit(
                "sim.toml",
                "start = \"lifimax-m16\"",
                "start = \"lifimax-ruler8\"",
            ),
        ),
        (
            "sweeps",
            "a garbage sweeps file",
            write("sweeps/paper.toml", "[sweep.bad]\nname = 1"),
        ),
        (
            "depth",
            "a range no sweep sees",
            edit("sim.toml", "range_m = [0.1, 1.0]", "range_m = [5.0, 6.0]"),
        ),
        (
            "depth",
            "a mask that is no file",
            edit(
                "sim.toml",
                "range_m = [0.1, 1.0]",
                "range_m = [0.1, 1.0]\nmask = \"nope.npy\"",
            ),
        ),
        (
            "calibration",
            "a reference that is not N x 2",
            Box::new(|dir: &Path| {
                pptof::io::npy::write_f64(&dir.join("ref.npy"), &[3], &[1.0, 2.0, 3.0]).unwrap();
            }),
        ),
        (
            "sim",
            "another seed",
            edit("sim.toml", "seed = 1", "seed = 2"),
        ),
    ];
    let (mut passed, mut refused) = (0, 0);
    for (section, what, mutate) in &mutants {
        let dir = tempfile::tempdir().unwrap();
        let path = shipped_sim(dir.path());
        mutate(dir.path());
        let verdict = Config::load(&path)
            .map_err(|e| e.to_string())
            .and_then(|cfg| {
                let checked = pptof::daemon::check(&cfg).map_err(|e| e.to_string());
                let started = bench::try_spawn_file(&path)
                    .map(|d| d.shutdown().unwrap())
                    .map_err(|e| e.to_string());
                assert_eq!(
                    checked, started,
                    "[{section}] {what}: check-config and start disagree"
                );
                checked
            });
        match verdict {
            Ok(()) => passed += 1,
            Err(e) => {
                refused += 1;
                assert!(
                    e.contains(".toml") || e.contains(".npy"),
                    "[{section}] {what}: names no file: {e}"
                );
            }
        }
    }
    assert_eq!(
        (passed, refused),
        (5, mutants.len() - 5),
        "the mutants that should pass do"
    );
}

/// `sweep load config/sweeps/paper.toml` on the shipped simulated bench gets the verdict
/// that file got at start: every sweep loaded, `openvlc-m4` (whose delays the depth range
/// of interest leaves too few) named as refused at `start`, and refused when started.
#[test]
fn sweep_load_of_the_shipped_sweeps_agrees_with_the_start() {
    let dir = tempfile::tempdir().unwrap();
    let d = bench::spawn_file(&shipped_sim(dir.path()));
    let mut c = Client::connect(&d.socket).unwrap();
    let loaded_at_start = c.status().unwrap().sweeps;
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sweeps/paper.toml");
    let reply = c
        .request(
            Command::LoadSweep {
                toml: std::fs::read_to_string(&file).unwrap(),
                file: file.display().to_string(),
            },
            T,
        )
        .unwrap()
        .unwrap();
    let mut loaded: Vec<String> = serde_json::from_value(reply["loaded"].clone()).unwrap();
    loaded.sort();
    assert_eq!(loaded, loaded_at_start, "{reply}");
    let outside = reply["outside_range"].as_object().unwrap();
    assert_eq!(
        outside.keys().collect::<Vec<_>>(),
        ["openvlc-m4"],
        "{reply}"
    );
    match c.request(
        Command::Start {
            sweep: Some("openvlc-m4".into()),
        },
        T,
    ) {
        Err(ClientError::Refused { kind, message, .. }) => {
            assert_eq!(kind, "out_of_range");
            assert_eq!(Some(&message.as_str().into()), outside.get("openvlc-m4"));
        }
        other => panic!("not refused: {other:?}"),
    }
    d.shutdown().unwrap();
}
