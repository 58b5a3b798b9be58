//! A lab bench from no reference to calibrated depth, through the lab path: the Royale
//! backend on the simulated libroyale (no `[sim]`), its `[calibration] reference` not
//! written yet. The daemon starts uncalibrated (depth refused with the reason, raw sweeps
//! run), `pptof calibrate --live` calibrates over the plane the camera sees and hands the
//! curve to the daemon, which serves depth within its bounds without a restart and starts
//! calibrated from the files it wrote; `pptof doctor` fails on the calibration alone before
//! and passes every check after.

use super::royale::ONE_CAMERA;
use super::run::pptof;
use super::*;

/// The small bench's scene with its star and backdrop replaced by one plane 25 cm in front
/// of the camera, tilted 17 degrees about the vertical (so its pixels' paths spread over
/// the lag and fill in the curve between delays).
fn plane_scene(dir: &Path) -> String {
    let scene = std::fs::read_to_string(dir.join("scene.toml")).unwrap();
    let head = &scene[..scene.find("[[object]]").unwrap()];
    format!(
        "{head}[[object]]\nkind = \"plane\"\npoint_m = [0.07, 0.215, 0.85]\n\
         normal = [0.3, 0.0, -1.0]\nreflectivity = 0.8\n"
    )
}

/// `pptof doctor` on the bench: its simulated instruments, the repository's udev rules as
/// installed, this user's own group; its output contains `line`, and every other check
/// passes (the instruments the daemon holds are warnings): all ok once calibrated, the
/// calibration the one failure before.
fn doctor_says(d: &Handle, dir: &Path, line: &str) {
    let (psd, gpib) = {
        let b = d
            .sim
            .as_ref()
            .expect("the simulated instruments")
            .lock()
            .unwrap();
        (b.psd_path(), b.gpib_path())
    };
    let rules = dir.join("70-pptof.rules");
    std::fs::write(&rules, pptof::cli::doctor_rules()).unwrap();
    let group = std::process::Command::new("id")
        .arg("-gn")
        .output()
        .unwrap();
    let group = String::from_utf8(group.stdout).unwrap();
    // The simulated libroyale in the doctor's own process sees the camera through the
    // scene the environment names (pmd's sees the one on the USB bus).
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .env("PPTOF_SIM_ROYALE_SCENE", dir.join("scene.toml"))
        .args([
            "doctor",
            "--socket",
            d.socket.to_str().unwrap(),
            "--psd",
            psd.to_str().unwrap(),
            "--gpib",
            gpib.to_str().unwrap(),
            "--rules",
            rules.to_str().unwrap(),
            "--group",
            group.trim(),
            "--royale",
            "--royale-library",
            bench::royale_library().to_str().unwrap(),
            "--activation-code",
            "SIM-LEVEL2",
        ])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    println!("{text}");
    assert!(text.contains(line), "{text}");
    let fails = text.lines().filter(|l| l.starts_with("[FAIL]")).count();
    let calibrated = line.starts_with("[ ok ]");
    assert_eq!(fails, usize::from(!calibrated), "{text}");
    assert_eq!(out.status.success(), calibrated, "{text}");
    if calibrated {
        assert!(text.contains("all checks passed"), "{text}");
    }
}

/// Subscribe `c` to every output, start `small-16` and tally its next two frames against
/// `world`, paths less `offset` (m).
fn small_16_tally(c: &mut Client, world: &hw_sim::world::World, offset: f64) -> Tally {
    c.subscribe(&ALL).unwrap();
    c.request(
        Command::Start {
            sweep: Some("small-16".into()),
        },
        T,
    )
    .unwrap();
    let mut tally = Tally::default();
    let mut frames = 0;
    while frames < 2 {
        let f = c.next_frame(T).unwrap();
        if f.header.sweep == "small-16" {
            frames += 1;
            tally.add(world, &f, offset);
        }
    }
    tally
}

#[test]
fn an_uncalibrated_bench_calibrates_live_and_serves_depth_within_its_bounds() {
    let _one = ONE_CAMERA.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let cfg = bench::royale_bench_files(dir.path());
    std::fs::write(dir.path().join("scene.toml"), plane_scene(dir.path())).unwrap();
    std::fs::create_dir(dir.path().join("state")).unwrap();
    let text = std::fs::read_to_string(&cfg).unwrap();
    assert!(text.contains("reference = \"reference.npy\""));
    std::fs::write(
        &cfg,
        text.replace(
            "reference = \"reference.npy\"",
            "reference = \"state/reference.npy\"",
        )
        .replace("start = \"small-16\"", "start = \"\""),
    )
    .unwrap();
    let reference = dir.path().join("state/reference.npy");

    // Uncalibrated: it starts, says why depth is refused, and refuses depth with it.
    let d = spawn_file(&cfg);
    doctor_says(&d, dir.path(), "[FAIL] calibration: uncalibrated");
    let status = String::from_utf8(pptof_at(&d.socket, &["status"])).unwrap();
    assert!(status.contains("\ncalibration: uncalibrated: "), "{status}");
    let mut c = Client::connect(&d.socket).unwrap();
    let s = c.status().unwrap();
    assert_eq!(s.backend, "royale");
    assert!(!s.calibration.calibrated, "{:?}", s.calibration);
    let note = s.calibration.note.clone().unwrap();
    assert!(
        note.contains("state/reference.npy") && note.contains("pptof calibrate --live"),
        "{note}"
    );
    match c.subscribe(&["depth"]) {
        Err(ClientError::Refused { kind, message, .. }) => {
            assert_eq!(kind, "uncalibrated");
            assert!(message.contains("pptof calibrate --live"), "{message}");
        }
        other => panic!("depth while uncalibrated: {other:?}"),
    }
    drop(c);

    // The calibration, as a lab runs it.
    let out = pptof(&[
        "calibrate",
        "--live",
        "--plane",
        dir.path().join("scene.toml").to_str().unwrap(),
        "--socket",
        d.socket.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("calibration sweep 6/6"), "{stderr}");
    let line: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    println!("calibrate --live: {line}");
    assert_eq!(line["sweeps"], 6);
    assert_eq!(line["delays"], 201);
    assert_eq!(line["pixels_used"], 80 * 30, "{line}");
    let world = truth(dir.path());
    let scene_d_o = hw_sim::scene::SceneConfig::load(&dir.path().join("scene.toml"))
        .unwrap()
        .scene
        .depth_offset_m;
    // The calibrated curve peaks at zero lag, so its d_o is the scene's plus c times the
    // model curve's peak lag.
    let x_m = world.correlation.table(-5e-9, 1e-12, 10_001).peak_lag();
    let expect = scene_d_o + x_m * pptof_base::units::SPEED_OF_LIGHT;
    let d_o = line["depth_offset_m"].as_f64().unwrap();
    assert!((d_o - expect).abs() < 0.002, "d_o {d_o} vs {expect}");
    assert!(reference.is_file() && dir.path().join("state/reference.toml").is_file());
    let rows = line["daemon"]["rows"].as_u64().unwrap() as usize;
    assert!(rows >= 100, "{line}");

    // Calibrated without a restart: depth within its bounds.
    let mut c = Client::connect(&d.socket).unwrap();
    let s = c.status().unwrap();
    assert!(s.calibration.calibrated, "{:?}", s.calibration);
    assert_eq!(s.calibration.rows, rows);
    assert_eq!(s.counters.sweeps_uncalibrated, 6);
    // Paths less each curve's own d_o: the calibrated curve's lag origin differs from the
    // model's by x_m, and its d_o by c x_m.
    let mut tally = small_16_tally(&mut c, &world, d_o - scene_d_o);
    tally.errors.sort_by(f64::total_cmp);
    println!(
        "calibrated frames: {} of {} lit valid, {} of {} within 3 CRLB, median |path error| {:.2} mm",
        tally.lit_valid,
        tally.lit,
        tally.within,
        tally.judged,
        tally.errors[tally.errors.len() / 2] * 1e3
    );
    tally.assert_holds();
    drop(c);
    doctor_says(&d, dir.path(), "[ ok ] calibration: ");
    let status = String::from_utf8(pptof_at(&d.socket, &["status"])).unwrap();
    assert!(
        status.contains(&format!("\ncalibration: calibrated, {rows} rows from ")),
        "{status}"
    );
    d.shutdown().unwrap();

    // And the next start is calibrated from what was written.
    let d = spawn_file(&cfg);
    let mut c = Client::connect(&d.socket).unwrap();
    let s = c.status().unwrap();
    assert!(s.calibration.calibrated, "{:?}", s.calibration);
    assert_eq!(s.calibration.rows, rows);
    assert!((s.calibration.depth_offset_m - d_o).abs() < 1e-12);
    drop(c);
    d.shutdown().unwrap();
}

/// `set_reference` and `set_noise` refuse what the stage could not use and change nothing:
/// a curve with lags out of order, a d_o that is not finite, an impossible noise model,
/// and a daemon with nowhere to write either.
#[test]
fn a_bad_calibration_is_refused_and_nothing_changes() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let mut c = Client::connect(&d.socket).unwrap();
    let before = c.setup().unwrap();
    let good: Vec<[f64; 2]> = (0..16)
        .map(|i| [i as f64 * 1e-9, (i as f64 * 0.3).cos()])
        .collect();
    let mut swapped = good.clone();
    swapped.swap(3, 4);
    for (rows, d_o, words) in [
        (swapped, 6.0, "reference"),
        (good.clone(), f64::MAX, "depth_offset_m"),
    ] {
        match c.request(
            Command::SetReference {
                reference: rows,
                depth_offset_m: d_o,
            },
            T,
        ) {
            Err(ClientError::Refused { kind, message, .. }) => {
                assert_eq!(kind, "bad_request");
                assert!(message.contains(words), "{message}");
            }
            other => panic!("{words}: {other:?}"),
        }
    }
    assert_eq!(c.setup().unwrap(), before);
    let written = std::fs::read(dir.path().join("reference.npy")).unwrap();
    // A daemon on the simulated world's own curve (no reference file) has nowhere to
    // write one.
    let dir2 = tempfile::tempdir().unwrap();
    let cfg = bench_files(dir2.path(), "");
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(&cfg, text.replace("reference = \"reference.npy\"\n", "")).unwrap();
    let d2 = spawn_file(&cfg);
    let mut c2 = Client::connect(&d2.socket).unwrap();
    match c2.request(
        Command::SetReference {
            reference: good,
            depth_offset_m: 6.0,
        },
        T,
    ) {
        Err(ClientError::Refused { kind, message, .. }) => {
            assert_eq!(kind, "bad_request");
            assert!(message.contains("nowhere"), "{message}");
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(
        std::fs::read(dir.path().join("reference.npy")).unwrap(),
        written
    );
    // A noise model: an impossible one, and one with nowhere to go (no `[sensor] file`).
    let model = |k: f64| Command::SetNoise {
        noise: pptof_protocol::wire::NoiseModel {
            electrons_per_dn: k,
            read_noise_e: 5.0,
            dark_offset_dn: 128.0,
            quantized: true,
        },
        comment: String::new(),
    };
    for (c, k, words) in [
        (&mut c, 1.0, "nowhere to keep a noise model"),
        (&mut c2, -1.0, "nowhere to keep a noise model"),
    ] {
        match c.request(model(k), T) {
            Err(ClientError::Refused { kind, message, .. }) => {
                assert_eq!(kind, "bad_request");
                assert!(message.contains(words), "{message}");
            }
            other => panic!("{other:?}"),
        }
    }
    assert_eq!(c.setup().unwrap(), before);
    let dir3 = tempfile::tempdir().unwrap();
    let d3 = spawn(dir3.path(), "[sensor]\nfile = \"noise.toml\"\n");
    let mut c3 = Client::connect(&d3.socket).unwrap();
    let before3 = c3.setup().unwrap();
    match c3.request(model(-1.0), T) {
        Err(ClientError::Refused { kind, message, .. }) => {
            assert_eq!(kind, "bad_request");
            assert!(message.contains("electrons_per_dn"), "{message}");
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(c3.setup().unwrap(), before3);
    assert!(!dir3.path().join("noise.toml").exists());
    drop(c3);
    d3.shutdown().unwrap();
    drop((c, c2));
    d.shutdown().unwrap();
    d2.shutdown().unwrap();
}

/// The words on `stderr` up to the line that contains `words` (which must come).
fn read_until(stderr: &mut impl std::io::BufRead, words: &str) -> String {
    let mut seen = String::new();
    loop {
        let mut line = String::new();
        assert!(
            stderr.read_line(&mut line).unwrap() > 0,
            "no `{words}` in: {seen}"
        );
        seen.push_str(&line);
        if line.contains(words) {
            return seen;
        }
    }
}

/// A bench on its data sheet's guess of the noise (4 e-/DN where the sensor has 1: each
/// pixel's sigma half its truth, so the CRLB promises twice the precision the frames
/// have) measures its sensor live, as a lab does: `pptof calibrate noise --live` asks for
/// the lens cap (the simulated libroyale's `lens_capped` knob), runs the dark sweep, asks
/// for the lens open, runs the flat one, and hands the model to the daemon, which writes
/// its `[sensor] file` and holds the CRLB with it without a restart; the next start reads
/// the file.
#[test]
fn a_bench_measures_its_noise_live_and_its_bounds_hold_with_it() {
    let _one = ONE_CAMERA.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let cfg = bench::royale_bench_files(dir.path());
    std::fs::create_dir(dir.path().join("state")).unwrap();
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(
        &cfg,
        format!("{text}\n[sensor]\nfile = \"state/noise.toml\"\nelectrons_per_dn = 4.0\n"),
    )
    .unwrap();
    let file = dir.path().join("state/noise.toml");
    let world = truth(dir.path());
    let d = spawn_file(&cfg);
    let mut c = Client::connect(&d.socket).unwrap();
    let s = c.status().unwrap();
    assert!(
        s.calibration.noise.starts_with("4.000 e-/DN")
            && s.calibration.noise.contains("not measured yet"),
        "{}",
        s.calibration.noise
    );
    // The CRLB on the guess: too small for the frames' errors.
    let tally_of = |c: &mut Client| {
        let tally = small_16_tally(c, &world, 0.0);
        c.request(Command::Stop, T).unwrap();
        c.request(Command::Unsubscribe, T).unwrap();
        tally
    };
    let guess = tally_of(&mut c);
    println!(
        "on the guess: {} of {} within 3 CRLB",
        guess.within, guess.judged
    );
    // With sigma at half its truth the fit and steady-light tests mark most lit pixels
    // (their residuals are four times the expected); the few that pass had quiet noise,
    // so their share within 3 of the too-small bounds is about 0.9 (280 of 310 seen), not
    // the 0.87 of errors at 1.5 of their sigma: below 0.95 is what the bound's promise
    // of 0.997 misses by many binomial errors.
    assert!(
        (guess.within as f64) < 0.95 * guess.judged as f64,
        "{guess:?}"
    );

    // The calibration, answering its prompts.
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(["calibrate", "noise", "--live", "--socket"])
        .arg(&d.socket)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let mut stderr = std::io::BufReader::new(child.stderr.take().unwrap());
    read_until(&mut stderr, "dark sweep: cap the lens");
    let cap = super::royale::Knob::set("lens_capped", 1);
    std::io::Write::write_all(&mut stdin, b"\n").unwrap();
    read_until(&mut stderr, "flat sweep: open the lens");
    drop(cap);
    std::io::Write::write_all(&mut stdin, b"\n").unwrap();
    let out = child.wait_with_output().unwrap();
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stderr, &mut rest).unwrap();
    assert!(out.status.success(), "{rest}");
    let line: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    println!("calibrate noise --live: {line}");
    let k = line["electrons_per_dn"].as_f64().unwrap();
    let read = line["read_noise_e"].as_f64().unwrap();
    let dark = line["dark_offset_dn"].as_f64().unwrap();
    let truth = &world.sensor;
    assert!((k / truth.electrons_per_dn - 1.0).abs() < 0.05, "{line}");
    assert!((read / truth.read_noise_e - 1.0).abs() < 0.15, "{line}");
    assert!((dark - 2.0 * truth.black_level_dn).abs() < 1.0, "{line}");

    // Taken without a restart, written whole, and the bounds hold with it.
    let measured = pptof::depth::noise::SensorNoise::load(&file).unwrap();
    assert_eq!(measured.electrons_per_dn, k);
    assert_eq!(c.setup().unwrap().noise, Some(measured.into()));
    let s = c.status().unwrap();
    assert!(
        s.calibration.noise.contains("measured (") && s.calibration.noise.contains("noise.toml"),
        "{}",
        s.calibration.noise
    );
    let printed = String::from_utf8(pptof_at(&d.socket, &["status"])).unwrap();
    assert!(
        printed.contains(&format!("\nnoise model: {:.3} e-/DN", k)),
        "{printed}"
    );
    let after = tally_of(&mut c);
    println!(
        "measured: {} of {} within 3 CRLB",
        after.within, after.judged
    );
    after.assert_holds();
    drop(c);
    d.shutdown().unwrap();
    let d = spawn_file(&cfg);
    let mut c = Client::connect(&d.socket).unwrap();
    assert_eq!(c.setup().unwrap().noise, Some(measured.into()));
    drop(c);
    d.shutdown().unwrap();
}
