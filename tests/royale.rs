//! The Royale backend against the simulated libroyale (`hw-sim/royale`, loaded at run time
//! as pmd's would be): a missing library and a missing symbol named; no camera, a camera id
//! not connected, access level 1 (the message names the activation code), an unsupported
//! use case and an exposure out of limits refused with what is allowed; then frames of
//! the right size and exposure, none poisoned (no use after the callback returned), frames
//! arriving faster than they are read counted as drops (every frame the library delivered
//! is a frame handed over or a drop), no call into the API from the callback, nothing
//! allocated by the callback, and a disconnect seen through Royale's event.
//!
//! The simulated library's state is one per process, so the scenario is one test.

use pptof::device::pmd::camera::Camera;
use pptof::device::royale::abi;
use pptof::device::royale::{RoyaleCamera, RoyaleError, Settings};
use std::ffi::{c_char, CString};
use std::path::Path;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

#[path = "it/bench.rs"]
mod bench;
#[path = "common/counting.rs"]
mod counting;
use bench::royale_library as library;
use counting::{Counting, ALLOCS};

#[global_allocator]
static A: Counting = Counting;

const SCENE: &str = r#"
[source]
kind = "lifimax"
symbols = 256

[emitter]
position_m = [0.05, 0.473, 0.563]
aim_m = [0.07, 0.215, 0.85]
transmit_power_w = 2e-4

[reference]
position_m = [0.07, 0.235, 0.60]
gain_v_per_a = 5e5

[camera]
position_m = [0.07, 0.215, 0.60]
look_at_m = [0.07, 0.215, 0.85]
width = 40
height = 16
pixel_pitch_m = [160e-6, 160e-6]

[scene]
depth_offset_m = 4.5

[[object]]
kind = "plane"
point_m = [0.0, 0.0, 0.85]
normal = [0.0, 0.0, -1.0]
reflectivity = 0.8
"#;

static DELAY_PS: AtomicU32 = AtomicU32::new(21_000);

extern "C" fn delay(_at_us: i64) -> u32 {
    DELAY_PS.load(Ordering::SeqCst)
}

fn settings(lib: &Path, code: Option<&str>) -> Settings {
    Settings {
        library: lib.to_owned(),
        activation_code: code.map(String::from),
        camera_id: None,
        use_case: "PPTOF_EXTREF_5FPS".into(),
        a_frame: 0,
        b_frame: 1,
        registers: Vec::new(),
        buffers: 4,
    }
}

fn refused(s: Settings) -> RoyaleError {
    match RoyaleCamera::open(s) {
        Ok(_) => panic!("opened"),
        Err(e) => e,
    }
}

#[test]
fn the_backend_through_every_refusal_then_frames_drops_and_a_disconnect() {
    // No library, and a library that is not Royale's.
    let e = refused(settings(Path::new("/no/such/libroyale.so"), None));
    assert!(
        matches!(e, RoyaleError::Library { .. }) && e.to_string().contains("/no/such/libroyale.so"),
        "{e}"
    );
    let e = refused(settings(Path::new("libm.so.6"), None));
    assert!(
        e.to_string()
            .contains("has no symbol `royale_camera_manager_create_with_code`"),
        "{e}"
    );

    let lib = library();
    let code = Some("SIM-LEVEL2");
    // Nothing attached: Royale lists no camera.
    let e = refused(settings(&lib, code));
    assert!(matches!(e, RoyaleError::NoCamera), "{e}");

    // SAFETY: the simulated library's own hooks, with the C types it exports.
    let sim = unsafe { libloading::Library::new(&lib) }.unwrap();
    let attach: libloading::Symbol<
        unsafe extern "C" fn(*const c_char, u64, extern "C" fn(i64) -> u32, u32) -> u32,
    > = unsafe { sim.get(b"pptof_sim_royale_attach") }.unwrap();
    let knob: libloading::Symbol<unsafe extern "C" fn(*const c_char, i64) -> u32> =
        unsafe { sim.get(b"pptof_sim_royale_set") }.unwrap();
    let violations: libloading::Symbol<unsafe extern "C" fn() -> u64> =
        unsafe { sim.get(b"pptof_sim_royale_violations") }.unwrap();
    let sim_frames: libloading::Symbol<unsafe extern "C" fn() -> u64> =
        unsafe { sim.get(b"pptof_sim_royale_frames") }.unwrap();
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("plane.toml");
    std::fs::write(&scene, SCENE).unwrap();
    let scene = CString::new(scene.to_str().unwrap()).unwrap();
    assert_eq!(unsafe { attach(scene.as_ptr(), 7, delay, 1) }, abi::SUCCESS);

    // Level 1 without an activation code; a camera id that is not connected; a use case
    // the camera does not have.
    let e = refused(settings(&lib, None));
    assert!(
        matches!(e, RoyaleError::AccessLevel(1)) && e.to_string().contains("activation code"),
        "{e}"
    );
    let mut s = settings(&lib, code);
    s.camera_id = Some("SIM-2877C-0009".into());
    let e = refused(s);
    assert!(
        e.to_string().contains("SIM-2877C-0009") && e.to_string().contains("SIM-2877C-0000"),
        "{e}"
    );
    let mut s = settings(&lib, code);
    s.use_case = "MODE_EXTREF_9000FPS".into();
    let e = refused(s);
    assert!(
        e.to_string().contains("MODE_EXTREF_9000FPS")
            && e.to_string().contains("PPTOF_EXTREF_5FPS"),
        "{e}"
    );
    // Register writes need level 3: Royale's own text says why.
    let mut s = settings(&lib, code);
    s.registers = vec![("EXT_REF_ENABLE".into(), 1)];
    let e = refused(s);
    assert!(
        e.to_string().contains("write_registers") && e.to_string().contains("5006"),
        "{e}"
    );

    let mut cam = RoyaleCamera::open(settings(&lib, code)).unwrap();
    assert_eq!(cam.size(), (40, 16));
    assert_eq!(cam.id, "SIM-2877C-0000");
    let e = cam.configure(20_000, 5.0).unwrap_err();
    assert!(e.to_string().contains("10..=10000"), "{e}");
    cam.configure(2_000, 40.0).unwrap();
    cam.start().unwrap();
    let mut last = 0;
    for _ in 0..5 {
        let f = cam.next_frame(Duration::from_secs(2)).unwrap();
        assert_eq!((f.width, f.height, f.tap_a.len()), (40, 16, 640));
        assert_eq!(f.exposure_us, 2_000);
        assert!(f.timestamp_us > last);
        last = f.timestamp_us;
        assert!(
            !f.tap_a.contains(&hw_sim_poison()) && !f.tap_b.contains(&hw_sim_poison()),
            "a sample was read after the callback returned"
        );
        assert!(f.tap_a.iter().chain(&f.tap_b).all(|&v| v <= 4095));
        assert!(
            f.tap_a.iter().zip(&f.tap_b).any(|(a, b)| a != b),
            "no signal"
        );
    }
    // Not read for a second at 40 fps with 4 buffers: frames are dropped and counted, and
    // the callback allocates nothing while it copies and drops.
    let before = ALLOCS.load(Ordering::SeqCst);
    std::thread::sleep(Duration::from_secs(1));
    let during = ALLOCS.load(Ordering::SeqCst) - before;
    assert_eq!(during, 0, "allocations on the callback path");
    // The frames lost show as a gap in the sequence, as a board's would.
    let mut prev = cam.next_frame(Duration::from_secs(2)).unwrap().sequence;
    let gap = loop {
        let s = cam.next_frame(Duration::from_secs(2)).unwrap().sequence;
        if s != prev + 1 {
            break s - prev - 1;
        }
        prev = s;
    };
    assert!(gap > 10, "a gap of {gap} frames");
    cam.stop().unwrap();
    let c = &cam.counts;
    let (delivered, dropped, malformed) = (
        c.delivered.load(Ordering::SeqCst),
        c.dropped.load(Ordering::SeqCst),
        c.malformed.load(Ordering::SeqCst),
    );
    assert!(dropped > 10, "{dropped} drops");
    assert_eq!(malformed, 0);
    assert_eq!(delivered + dropped, unsafe { sim_frames() });
    assert_eq!(c.seen.load(Ordering::SeqCst), delivered + dropped);
    assert_eq!(
        unsafe { violations() },
        0,
        "a call into Royale from the callback"
    );

    // A disconnect: Royale says so, and no frame comes.
    cam.start().unwrap();
    cam.next_frame(Duration::from_secs(2)).unwrap();
    let key = CString::new("disconnect").unwrap();
    assert_eq!(unsafe { knob(key.as_ptr(), 1) }, abi::SUCCESS);
    assert!(!cam.is_connected());
    // Royale's event ends the wait at once (after the frames already handed over), rather
    // than after the timeout.
    let t0 = std::time::Instant::now();
    let e = loop {
        match cam.next_frame(Duration::from_secs(10)) {
            Ok(_) => continue,
            Err(e) => break e,
        }
    };
    assert!(t0.elapsed() < Duration::from_secs(2), "{:?}", t0.elapsed());
    assert!(e.to_string().contains("camera disconnected"), "{e}");
    let key = CString::new("reconnect").unwrap();
    assert_eq!(unsafe { knob(key.as_ptr(), 1) }, abi::SUCCESS);
    assert!(cam.is_connected());
    drop(cam);

    // Tap frames the use case does not have: a frame tells how many it has, and a stream
    // of frames none of which can be used is an error that says why, not "no frame".
    let mut s = settings(&lib, code);
    s.a_frame = 9;
    let mut cam = RoyaleCamera::open(s).unwrap();
    cam.configure(2_000, 40.0).unwrap();
    assert_eq!(cam.raw_frames_per_frame(Duration::from_secs(2)).unwrap(), 2);
    cam.start().unwrap();
    let e = cam
        .next_frame(Duration::from_millis(500))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("none usable")
            && e.contains(
                "the use case's frames hold 2 raw frames (0 to 1), and [royale] a_frame = 9"
            ),
        "{e}"
    );
    cam.stop().unwrap();
}

fn hw_sim_poison() -> u16 {
    0xDEAD
}

/// `pptof board --royale` lists the cameras Royale sees with their access level and, asked,
/// their use cases; no camera is an answer, a missing library an error naming it.
#[test]
fn board_royale_lists_cameras_and_use_cases() {
    let lib = library();
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("plane.toml");
    std::fs::write(&scene, SCENE).unwrap();
    let board = |args: &[&str], scene: Option<&Path>| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"));
        cmd.args(["board", "--royale", "--library"])
            .arg(&lib)
            .args(args);
        cmd.env_remove("PPTOF_SIM_ROYALE_SCENE")
            .env_remove("PPTOF_ROYALE_CODE");
        if let Some(s) = scene {
            cmd.env("PPTOF_SIM_ROYALE_SCENE", s);
        }
        cmd.output().unwrap()
    };
    let o = board(&[], None);
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("lists none"));
    let o = board(&["--list-use-cases"], Some(&scene));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}");
    assert_eq!(
        out.lines().collect::<Vec<_>>(),
        [
            "SIM-2877C-0000 (access level 1)",
            "  MODE_9_5FPS",
            "  PPTOF_EXTREF_5FPS"
        ]
    );
    let o = board(&["--activation-code", "SIM-LEVEL2"], Some(&scene));
    assert!(String::from_utf8_lossy(&o.stdout).contains("(access level 2)"));
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(["board", "--royale", "--library", "/no/such/libroyale.so"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("/no/such/libroyale.so"));
}

/// `pptof doctor --royale` checks the library, the cameras Royale lists and their access
/// level, each failure with what to do.
#[test]
fn doctor_checks_the_royale_camera_and_its_access_level() {
    let lib = library();
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("plane.toml");
    std::fs::write(&scene, SCENE).unwrap();
    let doctor = |lib: &Path, code: Option<&str>| {
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"));
        cmd.args(["doctor", "--royale", "--royale-library"])
            .arg(lib)
            .args([
                "--psd", "/no/psd", "--gpib", "/no/gpib", "--socket", "/no/sock",
            ])
            .env("PPTOF_SIM_ROYALE_SCENE", &scene)
            .env_remove("PPTOF_ROYALE_CODE");
        if let Some(c) = code {
            cmd.env("PPTOF_ROYALE_CODE", c);
        }
        let o = cmd.output().unwrap();
        assert!(!o.status.success(), "the serial checks fail here");
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let out = doctor(&lib, None);
    assert!(
        out.contains("[ ok ] Royale:") && out.contains("loaded"),
        "{out}"
    );
    assert!(
        out.contains("[FAIL] Royale camera SIM-2877C-0000: access level 1, raw data needs 2")
            && out.contains("activation code"),
        "{out}"
    );
    let out = doctor(&lib, Some("SIM-LEVEL2"));
    assert!(
        out.contains("[ ok ] Royale camera SIM-2877C-0000: access level 2, use cases MODE_9_5FPS, PPTOF_EXTREF_5FPS"),
        "{out}"
    );
    let out = doctor(Path::new("/no/such/libroyale.so"), None);
    assert!(
        out.contains("[FAIL] Royale: cannot load the Royale library /no/such/libroyale.so")
            && out.contains("--royale-library"),
        "{out}"
    );
}
