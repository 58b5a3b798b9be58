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
    let with_ref = text.replace(
        "reference = \"/var/lib/pptof/reference.npy\"",
        "reference = \"scenes/boehler-25cm.toml\"",
    );
    let cfg = Config::parse(&with_ref, &root.join("config/pptofd.toml")).unwrap();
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
