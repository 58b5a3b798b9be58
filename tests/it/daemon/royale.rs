//! The daemon through the Royale backend on the simulated libroyale (`[royale] simulate`):
//! depth frames as good as the simulated USB board's (within 3 CRLB, lit pixels valid, no
//! unlit one), and a camera disconnected mid-sweep counted as a fault and recovered once
//! Royale sees it again.

use super::*;
use bench::royale_bench_files;
use std::ffi::{c_char, CString};

/// Royale's callback state is one slot per process (its callback has no user pointer), so
/// one daemon at a time in this test process may hold a Royale camera.
pub(crate) static ONE_CAMERA: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn the_royale_backend_serves_depth_within_its_bounds_and_recovers_from_a_disconnect() {
    let _one = ONE_CAMERA.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let d = spawn_file(&royale_bench_files(dir.path()));
    let world = truth(dir.path());
    let mut c = Client::connect(&d.socket).unwrap();
    let s = c.status().unwrap();
    assert_eq!(s.backend, "royale");
    // The camera's own lens (Royale's lens parameters, the scene's pinhole here, in f32)
    // is what camera_info reports.
    let scene = hw_sim::scene::SceneConfig::load(&dir.path().join("scene.toml")).unwrap();
    let pinhole = pptof::depth::intrinsics::from_scene(&scene);
    let info = s.camera_info.expect("camera_info");
    // The stage took the lens from the camera (the values alone would not tell: the
    // simulated lens is the scene's pinhole).
    let setup = c.setup().unwrap();
    let lens = setup.lens.expect("the camera's lens in the stage's setup");
    assert_eq!(lens.radial, [0.0; 3]);
    for (a, b) in info.camera_matrix.iter().zip(&pinhole.camera_matrix) {
        assert!(
            (a - b).abs() < 1e-3 * b.abs().max(1.0),
            "{info:?} vs {pinhole:?}"
        );
    }
    c.subscribe(&ALL).unwrap();
    let mut tally = Tally::default();
    for _ in 0..2 {
        let f = c.next_frame(T).unwrap();
        assert_eq!((f.header.width, f.header.height), (80, 30));
        assert_eq!(f.header.delays_ps.len(), 16);
        tally.add(&world, &f, 0.0);
    }
    tally.assert_holds();
    drop(c);

    // Unplugged mid-sweep: a counted fault; plugged back, sweeps go on.
    // SAFETY: the simulated library's own knob, with the C type it exports; the daemon
    // in this process loaded the same library.
    let lib = unsafe { libloading::Library::new(bench::royale_library()) }.unwrap();
    let knob: libloading::Symbol<unsafe extern "C" fn(*const c_char, i64) -> u32> =
        unsafe { lib.get(b"pptof_sim_royale_set") }.unwrap();
    let mut c = Client::connect(&d.socket).unwrap();
    let before = c.status().unwrap();
    let key = CString::new("disconnect").unwrap();
    assert_eq!(unsafe { knob(key.as_ptr(), 1) }, 0);
    let s = wait_status(&mut c, "the disconnect counted", |s| {
        s.counters.faults > before.counters.faults
    });
    assert!(s.last_fault.is_some(), "{s:?}");
    std::thread::sleep(Duration::from_millis(500));
    let key = CString::new("reconnect").unwrap();
    assert_eq!(unsafe { knob(key.as_ptr(), 1) }, 0);
    let after = s.counters.sweeps;
    wait_status(&mut c, "sweeps after the camera came back", |s| {
        s.counters.sweeps >= after + 2
    });
    d.shutdown().unwrap();
}

/// Royale settings that can never work do not start a daemon that faults forever: tap
/// frames the use case does not have (`a_frame = 9` on its two raw frames) and a frame rate
/// beyond the camera's 45 fps are refused at start, naming the config's line and what the
/// camera allows.
#[test]
fn royale_settings_the_camera_cannot_run_are_refused_at_start() {
    let _one = ONE_CAMERA.lock().unwrap_or_else(|p| p.into_inner());
    for (what, from, to, words) in [
        (
            "a tap frame the use case lacks",
            "simulate = true",
            "simulate = true\na_frame = 9",
            "[royale] a_frame = 9 (a_frame 9, b_frame 1): allowed: a raw frame of the use case `PPTOF_EXTREF_5FPS`, which has 2: 0 to 1",
        ),
        (
            "a frame rate beyond the camera's",
            "frame_rate_hz = 45.0",
            "frame_rate_hz = 60.0",
            "[camera] frame_rate_hz = 60: allowed: a rate the camera's use case `PPTOF_EXTREF_5FPS` runs at",
        ),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let path = bench::royale_bench_files(dir.path());
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains(from), "{from}");
        std::fs::write(&path, text.replacen(from, to, 1)).unwrap();
        let e = bench::try_spawn_file(&path)
            .err()
            .unwrap_or_else(|| panic!("{what}: started"))
            .to_string();
        assert!(e.contains("pptofd.toml:") && e.contains(words), "{what}: {e}");
    }
}

/// Sets a knob of the simulated libroyale and puts it back to 0 when dropped, so a failed
/// test leaves the next one the scene's own lens.
pub(crate) struct Knob {
    set: unsafe extern "C" fn(*const c_char, i64) -> u32,
    key: CString,
    _lib: libloading::Library,
}

impl Knob {
    pub(crate) fn set(key: &str, value: i64) -> Knob {
        // SAFETY: the simulated library's own knob, with the C type it exports; the daemon
        // in this process loads the same library (one copy, so one state).
        let lib = unsafe { libloading::Library::new(bench::royale_library()) }.unwrap();
        let set = *unsafe {
            lib.get::<unsafe extern "C" fn(*const c_char, i64) -> u32>(b"pptof_sim_royale_set")
        }
        .unwrap();
        let key = CString::new(key).unwrap();
        assert_eq!(unsafe { set(key.as_ptr(), value) }, 0);
        Knob {
            set,
            key,
            _lib: lib,
        }
    }
}

impl Drop for Knob {
    fn drop(&mut self) {
        // SAFETY: as in `set`; the library is still loaded (held in `_lib`).
        unsafe { (self.set)(self.key.as_ptr(), 0) };
    }
}

/// A camera whose lens is not the scene's pinhole (its principal point 1.0 px right and
/// 0.5 px down of the scene's): the status, `pptof grab`'s camera_info.yaml and a replay of
/// a recording all carry the camera's lens, and each cloud is the reprojection of its
/// depth image through that camera_info within 1e-6 m.
#[test]
fn grab_and_replay_write_the_camera_s_own_lens_and_their_clouds_reproject_from_it() {
    let _one = ONE_CAMERA.lock().unwrap_or_else(|p| p.into_inner());
    let _x = Knob::set("principal_x_mpx", 1000);
    let _y = Knob::set("principal_y_mpx", 500);
    let dir = tempfile::tempdir().unwrap();
    let d = spawn_file(&royale_bench_files(dir.path()));
    let scene = hw_sim::scene::SceneConfig::load(&dir.path().join("scene.toml")).unwrap();
    let pinhole = pptof::depth::intrinsics::from_scene(&scene);
    let info = Client::connect(&d.socket)
        .unwrap()
        .status()
        .unwrap()
        .camera_info
        .unwrap();
    let (cx, cy) = (info.camera_matrix[2], info.camera_matrix[5]);
    assert!(
        (cx - pinhole.camera_matrix[2] - 1.0).abs() < 1e-4,
        "{info:?}"
    );
    assert!(
        (cy - pinhole.camera_matrix[5] - 0.5).abs() < 1e-4,
        "{info:?}"
    );
    let socket = d.socket.clone();
    let run = |args: &[&str]| pptof_at(&socket, args);
    let grab = dir.path().join("grab");
    let rec = dir.path().join("s.pptof");
    run(&["grab", "-n", "2", "--out", grab.to_str().unwrap()]);
    run(&["record", "-n", "2", "--out", rec.to_str().unwrap()]);
    d.shutdown().unwrap();
    let replay = dir.path().join("replay");
    run(&[
        "replay",
        rec.to_str().unwrap(),
        "--out",
        replay.to_str().unwrap(),
    ]);
    for out in [&grab, &replay] {
        let yaml = std::fs::read_to_string(out.join("camera_info.yaml")).unwrap();
        let k = super::outputs::yaml_matrix(&yaml, "camera_matrix");
        assert!(
            (k[2] - cx).abs() < 1e-9 && (k[5] - cy).abs() < 1e-9,
            "{}: {k:?} vs the camera's cx {cx}, cy {cy}",
            out.display()
        );
        super::outputs::cloud_is_the_reprojection_of_the_depth(out, 2);
    }
}

/// The paper's 20 mm worst case (9 frames in 10) planned on the daemon in bench seconds at
/// the camera's 45 fps: the plan's exposure is within the camera's limits and the
/// brightest planned tap's saturation margin, it takes no more bench seconds than the best
/// plan at the frame's own exposure, the frames come at its exposure in about its bench
/// seconds, and 9 in 10 of 20 of them have no valid star pixel beyond 20 mm (within the
/// 10 % that 20 frames can tell).
#[test]
fn a_worst_case_target_is_planned_in_bench_seconds_within_the_saturation_margin() {
    let _one = ONE_CAMERA.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let cfg = royale_bench_files(dir.path());
    let paper = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/sweeps/paper.toml"
    ))
    .unwrap();
    let star = paper
        .split("[[sweep]]")
        .find(|s| s.contains("name = \"star-20mm\""))
        .expect("the shipped star-20mm sweep");
    assert!(!star.contains("exposure_us"), "{star}");
    let sweeps = std::fs::read_to_string(dir.path().join("sweeps.toml")).unwrap();
    std::fs::write(
        dir.path().join("sweeps.toml"),
        format!("{sweeps}\n[[sweep]]{star}"),
    )
    .unwrap();
    // As config/sim-royale.toml: its frames come within a millisecond of their exposure,
    // so 2 ms of board's-clock margin (the default 20 ms discards the frame after each
    // delay change at 45 fps, adding bench seconds the plan did not count).
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(
        &cfg,
        text.replacen(
            "frame_rate_hz = 45.0",
            "frame_rate_hz = 45.0\nsettle_margin_ms = 2",
            1,
        ),
    )
    .unwrap();
    let world = truth(dir.path());
    let d = spawn_file(&cfg);
    let mut c = Client::connect(&d.socket).unwrap();
    c.subscribe(&["depth", "validity"]).unwrap();
    let first = c.next_frame(T).unwrap();
    assert_eq!(first.header.sweep, "small-16");
    let plan = c
        .request(
            Command::Start {
                sweep: Some("star-20mm".into()),
            },
            T,
        )
        .unwrap()
        .unwrap()["plan"]
        .clone();
    println!("plan: {plan}");
    let num =
        |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"));
    let exposure = num(&plan, "exposure_us");
    let raw = num(&plan, "raw_frames");
    assert_eq!(num(&plan, "frame_exposure_us"), 5000.0, "{plan}");
    assert!(exposure <= num(&plan, "saturation_limit_us"), "{plan}");
    // The simulated camera's exposure limits, 10 µs to 10 ms; at most one frame period.
    assert!((10.0..=10_000.0).contains(&exposure), "{plan}");
    assert!(exposure <= 1e6 / num(&plan, "frame_rate_hz"), "{plan}");
    assert_eq!(num(&plan, "frame_rate_hz"), 45.0, "{plan}");
    let seconds = num(&plan, "bench_seconds");
    assert!((seconds - raw / 45.0).abs() < 1e-9, "{plan}");
    let here = &plan["at_exposure"];
    assert_eq!(num(here, "exposure_us"), 5000.0, "{plan}");
    assert!(seconds <= num(here, "bench_seconds"), "{plan}");
    assert!(num(&plan, "predicted_max_m") <= 0.020, "{plan}");

    let (mut worst, mut bench_s) = (Vec::new(), Vec::new());
    while worst.len() < 20 {
        let f = c.next_frame(T).unwrap();
        if f.header.sweep != "star-20mm" {
            continue;
        }
        assert_eq!(f.header.raw_frames_used as f64, raw);
        assert_eq!(
            f.header.exposure_us as f64,
            exposure.round(),
            "{:?}",
            f.header
        );
        bench_s.push(f.header.bench_seconds);
        let depth = f.f32s("depth").unwrap().unwrap();
        let v = f.validity().unwrap().unwrap();
        let frame_worst = (0..v.len())
            .filter(|&i| v[i] == Validity::Valid as u8)
            .filter(|&i| (0.24..=0.28).contains(&world.pixels.truth_depth_m[i]))
            .map(|i| (depth[i] as f64 - world.pixels.truth_depth_m[i]).abs())
            .fold(0.0, f64::max);
        worst.push(frame_worst);
    }
    drop(c);
    d.shutdown().unwrap();
    bench_s.sort_by(f64::total_cmp);
    let mut sorted = worst.clone();
    sorted.sort_by(f64::total_cmp);
    let within = worst.iter().filter(|&&w| w <= 0.020).count();
    println!(
        "20 frames: worst |z error| per frame median {:.1} mm, 18th {:.1} mm, largest {:.1} mm; \
         {within} of 20 within 20 mm; bench seconds median {:.2} (planned {seconds:.2})",
        sorted[9] * 1e3,
        sorted[17] * 1e3,
        sorted[19] * 1e3,
        bench_s[10]
    );
    // Twenty frames cannot tell 9 in 10 from 8 in 10 (a plan that meets its 9 in 10
    // exactly leaves fewer than 18 of 20 within 20 mm a third of the time), but the
    // worst case is a narrow distribution: its 18th of 20 beyond 22 mm would be a plan
    // that misses its target by more than 10 %.
    assert!(
        sorted[17] <= 0.022,
        "{within} of 20 within 20 mm: {worst:?}"
    );
    // Late discards add a frame now and then.
    assert!(bench_s[10] <= seconds * 1.1, "{bench_s:?} vs {seconds}");
}
