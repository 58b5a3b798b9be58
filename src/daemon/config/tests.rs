//! The config's refusals: file, line, key and what is allowed.

use super::*;

fn parse(text: &str) -> Result<Config, ConfigError> {
    Config::parse(text, Path::new("/nonexistent/pptofd.toml"))
}

#[test]
fn an_unknown_key_names_the_file_line_and_allowed_keys() {
    let e = parse("[camera]\nbackend = \"usb\"\nexposure = 5\n").unwrap_err();
    let s = e.to_string();
    assert!(s.contains("/nonexistent/pptofd.toml"), "{s}");
    assert!(s.contains("line 3"), "{s}");
    assert!(s.contains("exposure_us"), "{s}");
}

#[test]
fn an_out_of_range_value_names_its_line_and_range() {
    let e = parse("[daemon]\nmax_clients = 0\n").unwrap_err();
    assert_eq!(
        e.to_string(),
        "/nonexistent/pptofd.toml:2: [daemon] max_clients = 0: allowed: 1 to 1024"
    );
    let e = parse("[daemon]\nsocket_mode = \"0666\"\n").unwrap_err();
    assert!(e.to_string().contains("never world-writable"), "{e}");
    let e = parse("[depth]\nrange_m = [2.0, 1.0]\n").unwrap_err();
    assert!(
        e.to_string().starts_with("/nonexistent/pptofd.toml:2:"),
        "{e}"
    );
    let e = parse("[camera]\nbackend = \"gige\"\n").unwrap_err();
    assert!(e.to_string().contains("`sim`, `usb`"), "{e}");
    let e = parse("[depth]\nqueue = 2\nrealtime_priority = 100\n").unwrap_err();
    assert_eq!(
        e.to_string(),
        "/nonexistent/pptofd.toml:3: [depth] realtime_priority = 100: allowed: 0 to 99"
    );
    let e = parse("[depth]\nrealtime_priority = -1\n").unwrap_err();
    assert!(e.to_string().contains("line 2"), "{e}");
}

#[test]
fn the_depth_threads_ask_for_real_time_priority_10_unless_told() {
    assert_eq!(DepthSection::default().realtime_priority, 10);
    // The shipped config says so too (and tests/it/realtime.rs runs 0 and 7).
    let line = DEFAULT_CONFIG
        .lines()
        .find(|l| l.starts_with("realtime_priority"))
        .unwrap();
    assert!(line.starts_with("realtime_priority = 10 "), "{line}");
}

#[test]
fn a_real_bench_needs_a_calibrated_reference() {
    let e = parse("[camera]\nbackend = \"usb\"\n").unwrap_err();
    assert!(e.to_string().contains("pptof calibrate"), "{e}");
}

#[test]
fn an_impossible_noise_model_names_its_file_line_and_range() {
    let e = parse("[sensor]\nread_noise_e = 5.0\nelectrons_per_dn = 0.0\n").unwrap_err();
    assert_eq!(
        e.to_string(),
        "/nonexistent/pptofd.toml:3: [sensor] electrons_per_dn = 0: allowed: above 0, at most 1e6 e-/DN"
    );
    let e = parse("[sensor]\nread_noise_e = nan\n").unwrap_err();
    assert!(
        e.to_string()
            .starts_with("/nonexistent/pptofd.toml:2: [sensor] read_noise_e = NaN"),
        "{e}"
    );
    let e = parse("[depth]\nfalse_alarm = 0.5\n").unwrap_err();
    assert!(
        e.to_string()
            .contains(":2: [depth] false_alarm = 0.5: allowed: above 0"),
        "{e}"
    );
    let e = parse("[sensor]\nnoise = \"guess\"\n").unwrap_err();
    assert!(
        e.to_string().contains("expected `model` or `residual`"),
        "{e}"
    );
    // A model file is read and checked when the config is.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("noise.toml");
    std::fs::write(
        &file,
        "electrons_per_dn = -2\nread_noise_e = 5\ndark_offset_dn = 128\n",
    )
    .unwrap();
    std::fs::write(dir.path().join("scene.toml"), "").unwrap();
    let cfg = format!(
        "[scene]\nfile = \"scene.toml\"\n[sensor]\nfile = {:?}\n",
        file.display().to_string()
    );
    let e = Config::parse(&cfg, &dir.path().join("pptofd.toml")).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{}:1: electrons_per_dn = -2: allowed: above 0, at most 1e6 e-/DN",
            file.display()
        )
    );
    std::fs::write(
        &file,
        "electrons_per_dn = 2.5\nread_noise_e = 7\ndark_offset_dn = 80\n",
    )
    .unwrap();
    let ok = Config::parse(&cfg, &dir.path().join("pptofd.toml")).unwrap();
    assert_eq!(ok.noise_model.unwrap().electrons_per_dn, 2.5);
    let residual = Config::parse(
        "[scene]\nfile = \"scene.toml\"\n[sensor]\nnoise = \"residual\"\n",
        &dir.path().join("pptofd.toml"),
    )
    .unwrap();
    assert!(residual.noise_model.is_none());
    let keys = Config::parse(
        "[scene]\nfile = \"scene.toml\"\n",
        &dir.path().join("p.toml"),
    );
    assert_eq!(keys.unwrap().noise_model, Some(SensorNoise::default()));
    // Not written yet, in a folder that exists: the keys' model until a live calibration
    // writes it; in a folder that does not, refused with what is allowed.
    let later = Config::parse(
        "[scene]\nfile = \"scene.toml\"\n[sensor]\nfile = \"later.toml\"\nread_noise_e = 6\n",
        &dir.path().join("pptofd.toml"),
    )
    .unwrap();
    assert_eq!(later.noise_model.unwrap().read_noise_e, 6.0);
    let e = Config::parse(
        "[scene]\nfile = \"scene.toml\"\n[sensor]\nfile = \"no/such/noise.toml\"\n",
        &dir.path().join("pptofd.toml"),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("pptofd.toml:4: [sensor] file") && e.contains("calibrate noise --live"),
        "{e}"
    );
}

#[test]
fn the_royale_section_is_checked_when_its_backend_is_chosen() {
    let dir = tempfile::tempdir().unwrap();
    let lib = dir.path().join("libroyale.so");
    std::fs::write(&lib, b"").unwrap();
    let reference = dir.path().join("reference.npy");
    std::fs::write(&reference, b"").unwrap();
    let cfg = |royale: &str| {
        format!(
            "[camera]\nbackend = \"royale\"\n[calibration]\nreference = {:?}\n[royale]\n{royale}",
            reference.display().to_string()
        )
    };
    let e = parse(&cfg("camera_id = \"\"\n")).unwrap_err();
    assert!(
        e.to_string().contains("[royale] use_case = (missing)"),
        "{e}"
    );
    let e = parse(&cfg(
        "use_case = \"X\"\nlibrary = \"/no/such/libroyale.so\"\n",
    ))
    .unwrap_err();
    assert!(
        e.to_string()
            .starts_with("/nonexistent/pptofd.toml:7: [royale] library"),
        "{e}"
    );
    let e = parse(&cfg("use_case = \"X\"\na_frame = 1\nb_frame = 1\n")).unwrap_err();
    assert!(
        e.to_string().contains("two different raw-frame indices"),
        "{e}"
    );
    let e = parse(&cfg("use_case = \"X\"\nactivation = \"1\"\n")).unwrap_err();
    assert!(e.to_string().contains("activation_code"), "{e}");
    let c = parse(&cfg(&format!(
        "use_case = \"X\"\nlibrary = {:?}\nactivation_code = \"secret\"\n[[royale.registers]]\nname = \"EXT\"\nvalue = 1\n",
        lib.display().to_string()
    )))
    .unwrap();
    let s = c.royale.settings().unwrap();
    assert_eq!(s.registers, vec![("EXT".to_string(), 1)]);
    assert!(
        !format!("{s:?}").contains("secret"),
        "the code is never shown"
    );
}
