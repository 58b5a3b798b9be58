//! pptofd as a process: systemd notifications and SIGTERM mid-sweep, the client commands
//! (grab, record, replay, doctor), the Python example, a backend not built in.

use super::outputs::{cloud_is_the_reprojection_of_the_depth, read_ply};
use super::*;

#[test]
fn the_process_notifies_systemd_and_stops_on_sigterm_mid_sweep_within_two_seconds() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = bench_files(dir.path(), "");
    let notify = dir.path().join("notify.sock");
    let listener = UnixDatagram::bind(&notify).unwrap();
    listener.set_read_timeout(Some(T)).unwrap();
    let socket = dir.path().join("other.sock");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_pptofd"))
        .arg("--config")
        .arg(&cfg)
        .arg("--socket")
        .arg(&socket)
        .env("NOTIFY_SOCKET", &notify)
        .env("WATCHDOG_USEC", "200000")
        .stderr(std::process::Stdio::null())
        .spawn()
        .map(Reaper)
        .unwrap();
    let mut buf = [0u8; 512];
    let mut got = Vec::new();
    let recv = |buf: &mut [u8]| {
        let n = listener.recv(buf).unwrap();
        // sd_notify(3) allows a closing newline; the crate sends one.
        String::from_utf8_lossy(&buf[..n]).trim_end().to_string()
    };
    while !got.iter().any(|m: &String| m.starts_with("READY=1")) {
        got.push(recv(&mut buf));
    }
    assert!(
        UnixStream::connect(&socket).is_ok(),
        "ready means the socket answers"
    );
    assert!(
        !dir.path().join("pptof.sock").exists(),
        "--socket overrides the config's socket"
    );
    while !got.iter().any(|m| m == "WATCHDOG=1") {
        got.push(recv(&mut buf));
    }
    // Mid-sweep: frames are flowing.
    let mut c = Client::connect(&socket).unwrap();
    c.subscribe(&["path"]).unwrap();
    c.next_frame(T).unwrap();
    let t0 = Instant::now();
    signal(&child, "-TERM");
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(t0.elapsed() < Duration::from_secs(3), "still running");
        std::thread::sleep(Duration::from_millis(10));
    };
    let took = t0.elapsed();
    assert!(status.success(), "{status}");
    assert!(took < Duration::from_secs(2), "stopped in {took:?}");
    assert!(!socket.exists(), "socket removed");
    listener
        .set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    while let Ok(n) = listener.recv(&mut buf) {
        got.push(String::from_utf8_lossy(&buf[..n]).into_owned());
    }
    assert!(got.iter().any(|m| m.starts_with("STOPPING=1")), "{got:?}");
}

#[test]
fn the_client_commands_grab_record_and_replay_through_the_process() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = bench_files(dir.path(), "");
    let socket = dir.path().join("pptof.sock");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_pptofd"))
        .arg("--config")
        .arg(&cfg)
        .stderr(std::process::Stdio::null())
        .spawn()
        .map(Reaper)
        .unwrap();
    wait_for_socket(&socket, &mut child);
    let pptof = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
            .args(args)
            .arg("--socket")
            .arg(&socket)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap()
    };
    let grab = dir.path().join("grab");
    let scene = dir.path().join("scene.toml");
    let line = pptof(&[
        "grab",
        "-n",
        "2",
        "--out",
        grab.to_str().unwrap(),
        "--truth",
        scene.to_str().unwrap(),
    ]);
    let v: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
    assert_eq!(v["frames"], 2);
    let median = v["error"]["median_abs_error_m"].as_f64().unwrap();
    assert!(median < 0.05, "{line}");
    assert_eq!(v["error"]["unlit_valid"], 0, "{line}");
    assert!(
        v["error"]["path_within_3crlb"].as_f64().unwrap() > 0.97,
        "{line}"
    );
    let depth = pptof::io::npy::read(&grab.join("depth.npy")).unwrap();
    assert_eq!(depth.shape, vec![2, 30, 80]);
    for f in ["depth.png", "cloud.ply", "amplitude.npy", "validity.npy"] {
        assert!(grab.join(f).exists(), "{f}");
    }
    cloud_is_the_reprojection_of_the_depth(&grab, 2);
    let status: serde_json::Value =
        serde_json::from_str(pptof(&["status", "--json"]).trim()).unwrap();
    assert_eq!(status["backend"], "sim");
    let watch = pptof(&["watch", "--interval", "0.3", "--count", "2"]);
    assert_eq!(watch.lines().count(), 3, "{watch}");
    assert!(watch.lines().nth(2).unwrap().contains("running"), "{watch}");
    let sweeps = dir.path().join("more.toml");
    std::fs::write(
        &sweeps,
        "[[sweep]]\nname = \"six\"\nscheme = \"uniform\"\ncount = 6\nstart_ns = 18.0\nwidth_ns = 8.0\n",
    )
    .unwrap();
    assert!(pptof(&["sweep", "load", sweeps.to_str().unwrap()]).contains("six"));
    assert!(pptof(&["sweep", "start", "six"]).contains("six"));
    let line = pptof(&["grab", "-n", "3", "--out", grab.to_str().unwrap()]);
    assert!(line.contains("\"sweep\":\"six\""), "{line}");
    pptof(&["sweep", "stop"]);
    // The acquisition stops at its next state change.
    let t0 = Instant::now();
    loop {
        let status: serde_json::Value =
            serde_json::from_str(pptof(&["status", "--json"]).trim()).unwrap();
        if status["state"] == "idle" {
            break;
        }
        assert!(t0.elapsed() < T, "{status}");
        std::thread::sleep(Duration::from_millis(50));
    }
    pptof(&["sweep", "start", "small-16"]);
    let rec = dir.path().join("s.pptof");
    pptof(&["record", "-n", "2", "--out", rec.to_str().unwrap()]);
    signal(&child, "-INT");
    assert!(child.wait().unwrap().success());
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(["replay", rec.to_str().unwrap(), "--out"])
        .arg(dir.path().join("replay"))
        .arg("--truth")
        .arg(&scene)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["frames"], 2);
    assert!(v["error"]["median_abs_error_m"].as_f64().unwrap() < 0.05);
    cloud_is_the_reprojection_of_the_depth(&dir.path().join("replay"), 2);
    // `--frame world`: the same points in the scene's bench frame, and the header says so.
    let world = dir.path().join("replay-world");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(["replay", rec.to_str().unwrap(), "--frame", "world", "--out"])
        .arg(&world)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (header, points) = read_ply(&world.join("cloud.ply"));
    assert!(header.contains("comment frame world"), "{header}");
    let (_, camera) = read_ply(&dir.path().join("replay/cloud.ply"));
    assert_eq!(points.len(), camera.len());
    // Rigid: the distances between points are the same in both frames.
    let d = |p: &[f32; 4], q: &[f32; 4]| {
        (0..3)
            .map(|k| (p[k] - q[k]) as f64)
            .map(|x| x * x)
            .sum::<f64>()
            .sqrt()
    };
    let n = points.len() - 1;
    assert!((d(&points[0], &points[n]) - d(&camera[0], &camera[n])).abs() < 1e-5);
    assert!(d(&points[0], &camera[0]) > 1e-3, "the frames differ");
    // With the daemon gone, the client says what to do.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(["status", "--socket"])
        .arg(&socket)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("Is pptofd running?"));
    // A socket path that is a regular file is said to be one, not a daemon gone.
    std::fs::write(&socket, "not a socket").unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(["status", "--socket"])
        .arg(&socket)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        err.contains("It is not a socket") && !err.contains("stopped without removing"),
        "{err}"
    );
}

#[test]
fn the_python_example_in_the_docs_reads_a_depth_frame() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let out = std::process::Command::new("python3")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/docs/examples/read_depth_raw.py"
        ))
        .arg(&d.socket)
        .arg("--no-numpy")
        .output()
        .expect("python3 (Debian's, or the machine's CPython) runs the example");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["shape"], serde_json::json!([30, 80]));
    assert!(v["valid"].as_u64().unwrap() > 80 * 30 / 2, "{v}");
    let z = v["median_depth_m"].as_f64().unwrap();
    assert!((0.2..1.05).contains(&z), "{v}");
    d.shutdown().unwrap();
}

#[cfg(not(feature = "v4l2"))]
#[test]
fn a_v4l2_bench_without_the_feature_says_how_to_build_it() {
    let dir = tempfile::tempdir().unwrap();
    let reference = dir.path().join("reference.npy");
    pptof::io::npy::write_f64(&reference, &[3, 2], &[-1e-9, 0.0, 0.0, 1.0, 1e-9, 0.0]).unwrap();
    let path = dir.path().join("v4l2.toml");
    std::fs::write(
        &path,
        "[camera]\nbackend = \"v4l2\"\n[calibration]\nreference = \"reference.npy\"\n",
    )
    .unwrap();
    let e = Handle::spawn(Options {
        config: Config::load(&path).unwrap(),
        socket: Some(dir.path().join("s.sock")),
        notifier: Notifier::none(),
        signals: false,
    })
    .err()
    .expect("no V4L2 in this build")
    .to_string();
    assert!(
        e.contains("--features v4l2") && e.contains("v4l2.toml"),
        "{e}"
    );
}

#[test]
fn doctor_explains_each_check_against_a_running_daemon() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let (psd, gpib) = {
        let b = d.sim.as_ref().unwrap().lock().unwrap();
        (b.psd_path(), b.gpib_path())
    };
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .arg("doctor")
        .arg("--socket")
        .arg(&d.socket)
        .arg("--psd")
        .arg(&psd)
        .arg("--gpib")
        .arg(dir.path().join("no-such-gpib"))
        .arg("--rules")
        .arg(dir.path().join("no-rules"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    // Something failed (at least the missing controller and rules): exit code 1.
    assert_eq!(out.status.code(), Some(1), "{text}");
    let line = |prefix: &str, what: &str| {
        text.lines()
            .any(|l| l.starts_with(prefix) && l.contains(what))
    };
    // The running daemon holds its delayer: named, and not talked to behind its back.
    let me = format!("pid {} (", std::process::id());
    assert!(
        text.lines()
            .any(|l| l.starts_with("[warn] delayer:") && l.contains("held by") && l.contains(&me)),
        "{text}"
    );
    // The simulated delayer's pty is not in group pptof: the rules were not applied to it.
    assert!(
        line("[warn] delayer:", "udev rules were not applied"),
        "{text}"
    );
    assert!(line("[FAIL] GPIB controller:", "is not there"), "{text}");
    assert!(line("[FAIL] udev rules:", "not installed"), "{text}");
    assert!(line("[ ok ] pptofd 0.1.0", "backend sim"), "{text}");
    assert!(
        text.contains("-> sudo install -m 644 udev/70-pptof.rules"),
        "{text}"
    );
    let _ = gpib;
    // Named no device, against the simulated bench: nothing to check but the daemon, and
    // every check passes (a demo user's `pptof doctor` is green).
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .arg("doctor")
        .arg("--socket")
        .arg(&d.socket)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert!(
        text.starts_with("[ ok ] bench: ") && text.contains("backend sim"),
        "{text}"
    );
    assert!(text.trim_end().ends_with("all checks passed"), "{text}");
    d.shutdown().unwrap();
}

#[test]
fn a_closed_stdout_ends_a_client_command_quietly_with_status_0() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    // `pptof watch | head -1`: the reader goes away while watch still prints.
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(["watch", "--interval", "0.05", "--socket"])
        .arg(&d.socket)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .map(Reaper)
        .unwrap();
    let mut first = [0u8; 1];
    child.stdout.take().unwrap().read_exact(&mut first).unwrap();
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(t0.elapsed() < T, "watch kept running with nobody reading");
        std::thread::sleep(Duration::from_millis(10));
    };
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(status.success(), "{status}: {err}");
    assert!(err.is_empty(), "{err}");
    d.shutdown().unwrap();
}

/// Run pptofd on `cfg` with `--socket socket` until it ends (a panic if it still runs after
/// `T`); its status and stderr.
fn pptofd_to_the_end(cfg: &Path, socket: &Path) -> (std::process::ExitStatus, String) {
    let log = cfg.with_file_name("second.log");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_pptofd"))
        .arg("--config")
        .arg(cfg)
        .arg("--socket")
        .arg(socket)
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .map(Reaper)
        .unwrap();
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < T,
            "pptofd still runs: {}",
            std::fs::read_to_string(&log).unwrap()
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    (status, std::fs::read_to_string(&log).unwrap())
}

#[test]
fn a_socket_path_naming_a_file_is_refused_and_the_file_kept() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = bench_files(dir.path(), "");
    let file = dir.path().join("notes.txt");
    std::fs::write(&file, "a user's file").unwrap();
    let (status, err) = pptofd_to_the_end(&cfg, &file);
    assert!(!status.success(), "{err}");
    assert!(err.contains("is not a socket"), "{err}");
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "a user's file");
}

#[test]
fn a_second_daemon_on_a_taken_socket_opens_no_instrument() {
    let dir = tempfile::tempdir().unwrap();
    let first = spawn(dir.path(), "");
    let cfg = dir.path().join("pptofd.toml");
    let (status, err) = pptofd_to_the_end(&cfg, &first.socket);
    assert!(!status.success(), "{err}");
    assert!(err.contains("another daemon is listening"), "{err}");
    assert!(
        !err.contains("threshold generator"),
        "the second daemon programmed the threshold generator: {err}"
    );
    // The first still serves.
    let mut c = Client::connect(&first.socket).unwrap();
    assert!(c.status().is_ok());
    first.shutdown().unwrap();
}

#[test]
fn sighup_reloads_the_sweeps_file_and_keeps_serving() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = bench_files(dir.path(), "");
    let log = dir.path().join("stderr.log");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_pptofd"))
        .arg("--config")
        .arg(&cfg)
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .map(Reaper)
        .unwrap();
    let socket = dir.path().join("pptof.sock");
    wait_for_socket(&socket, &mut child);
    let sweeps = dir.path().join("sweeps.toml");
    let mut text = std::fs::read_to_string(&sweeps).unwrap();
    text.push_str(
        "\n[[sweep]]\nname = \"added\"\nscheme = \"uniform\"\ncount = 8\nstart_ns = 18.0\nwidth_ns = 8.0\n",
    );
    std::fs::write(&sweeps, &text).unwrap();
    signal(&child, "-HUP");
    let mut c = Client::connect(&socket).unwrap();
    wait_status(&mut c, "the added sweep loaded", |s| {
        s.sweeps.iter().any(|n| n == "added")
    });
    // A file that no longer parses leaves the library as it was.
    std::fs::write(&sweeps, "[[sweep]]\nname = \"broken\"\ncount = -1\n").unwrap();
    signal(&child, "-HUP");
    let t0 = Instant::now();
    while !std::fs::read_to_string(&log)
        .unwrap()
        .contains("was not reloaded")
    {
        assert!(
            t0.elapsed() < T,
            "{}",
            std::fs::read_to_string(&log).unwrap()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let s = c.status().unwrap();
    assert!(s.sweeps.iter().any(|n| n == "added"), "{:?}", s.sweeps);
    assert!(!s.sweeps.iter().any(|n| n == "broken"), "{:?}", s.sweeps);
    assert!(child.try_wait().unwrap().is_none(), "SIGHUP ended pptofd");
    signal(&child, "-TERM");
    let status = child.wait().unwrap();
    assert!(status.success(), "{status}");
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(text.contains("read at start only"), "{text}");
}

#[test]
fn the_simulated_benchs_folders_left_by_a_dead_daemon_are_removed() {
    let dir = tempfile::tempdir().unwrap();
    let tmp = dir.path().join("tmp");
    std::fs::create_dir(&tmp).unwrap();
    // A process that has ended: its pid names no process now.
    let mut gone = std::process::Command::new("true").spawn().unwrap();
    gone.wait().unwrap();
    let stale = tmp.join(format!("pptofd-sim-{}-0", gone.id()));
    std::fs::create_dir(&stale).unwrap();
    // One of a process that still runs (this test) stays.
    let alive = tmp.join(format!("pptofd-sim-{}-99", std::process::id()));
    std::fs::create_dir(&alive).unwrap();
    let cfg = bench_files(dir.path(), "");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_pptofd"))
        .arg("--config")
        .arg(&cfg)
        .env("TMPDIR", &tmp)
        .stderr(std::process::Stdio::null())
        .spawn()
        .map(Reaper)
        .unwrap();
    wait_for_socket(&dir.path().join("pptof.sock"), &mut child);
    assert!(!stale.exists(), "the dead daemon's folder is still there");
    assert!(alive.exists(), "a live process's folder was removed");
    let own = tmp.join(format!("pptofd-sim-{}-0", child.id()));
    assert!(own.is_dir(), "the daemon's own folder");
    signal(&child, "-TERM");
    assert!(child.wait().unwrap().success());
    assert!(!own.exists(), "removed at the end");
}

#[test]
fn client_text_cannot_forge_log_lines_and_repeated_starts_are_rate_limited() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = bench_files(dir.path(), "");
    let socket = dir.path().join("pptof.sock");
    let log = dir.path().join("pptofd.log");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_pptofd"))
        .arg("--config")
        .arg(&cfg)
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .map(Reaper)
        .unwrap();
    wait_for_socket(&socket, &mut child);
    let mut c = Client::connect(&socket).unwrap();
    c.request(
        Command::LoadSweep {
            toml: "[[sweep]]\nname = \"loaded\"\nscheme = \"uniform\"\ncount = 8\nstart_ns = 18.0\nwidth_ns = 8.0\n".into(),
            file: "x.toml\nFORGED: file".into(),
        },
        T,
    )
    .unwrap();
    let starts = 200;
    for _ in 0..starts {
        c.request(
            Command::Start {
                sweep: Some("small-8".into()),
            },
            T,
        )
        .unwrap();
    }
    signal(&child, "-TERM");
    assert!(child.wait().unwrap().success());
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(
        !text.lines().any(|l| l.starts_with("FORGED")),
        "a forged line:\n{text}"
    );
    // Sweep names with control characters are refused at load; file names are escaped.
    assert!(text.contains("x.toml\\nFORGED"), "{text}");
    let started = text.lines().filter(|l| l.contains("sweep started")).count();
    assert!(
        (2..=2 * pptof::daemon::logging::Repeats::BURST as usize).contains(&started),
        "{started} 'sweep started' lines for {starts} starts"
    );
}
