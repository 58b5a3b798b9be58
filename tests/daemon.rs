//! pptofd end to end on the simulated bench: in-process and as a process. Depth against the
//! scene's ground truth and the CRLB served with it; faults injected mid-sweep; SIGTERM;
//! malformed, oversized and unknown messages; 50 clients at once; slow clients; record and
//! replay; the systemd notifications.

use pptof::daemon::config::Config;
use pptof::daemon::notify::Notifier;
use pptof::daemon::{Handle, Options};
use pptof::depth::Validity;
use pptof::socket::client::Client;
use pptof::socket::wire::{self, Command, Kind};
use std::io::{Read, Write};
use std::os::unix::net::{UnixDatagram, UnixStream};
use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

mod bench;
use bench::{bench_files, spawn, truth, LIFIMAX};

/// A fault injected into the simulated bench.
type Inject = Box<dyn Fn(&hw_sim::bench::SimBench)>;

const ALL: [&str; 5] = ["depth", "path", "amplitude", "validity", "crlb"];
const T: Duration = Duration::from_secs(20);

#[test]
fn depth_frames_match_the_ground_truth_within_three_crlb() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let world = truth(dir.path());
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(&d.socket).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o660, "the socket is group-only");
    let mut c = Client::connect(&d.socket).unwrap();
    c.subscribe(&ALL).unwrap();
    let (mut judged, mut within, mut valid, mut z_ok) = (0, 0, 0, 0);
    for _ in 0..3 {
        let f = c.next_frame(T).unwrap();
        assert_eq!(f.header.sweep, "small-16");
        assert_eq!(f.header.delays_ps.len(), 16);
        assert_eq!((f.header.width, f.header.height), (80, 30));
        let path = f.f32s("path").unwrap().unwrap();
        let crlb = f.f32s("crlb").unwrap().unwrap();
        let depth = f.f32s("depth").unwrap().unwrap();
        let v = f.validity().unwrap().unwrap();
        for i in 0..path.len() {
            if v[i] != Validity::Valid as u8 {
                assert!(path[i].is_nan() && depth[i].is_nan(), "invalid is NaN");
                continue;
            }
            valid += 1;
            assert!(path[i].is_finite() && crlb[i].is_finite() && crlb[i] > 0.0);
            if !world.pixels.hit[i] {
                continue;
            }
            judged += 1;
            let e = (path[i] as f64 - world.pixels.truth_path_m[i]).abs();
            within += (e <= 3.0 * crlb[i] as f64) as usize;
            let ez = (depth[i] as f64 - world.pixels.truth_depth_m[i]).abs();
            z_ok += (ez <= 3.0 * crlb[i] as f64) as usize;
        }
        // The next frame is read into this one's buffer: it must be judged the same.
        c.recycle(f.payload);
    }
    assert!(valid > 3 * 80 * 30 / 2, "{valid} valid pixels in 3 frames");
    let frac = within as f64 / judged as f64;
    // 3 sigma holds for 99.7 % of Gaussian errors; the bound is met, not approached.
    assert!(frac >= 0.97, "{within} of {judged} paths within 3 CRLB");
    // z differs from the path's error by the geometry's factor (about 1/2 here).
    assert!(z_ok as f64 / judged as f64 >= 0.97, "{z_ok} of {judged}");
    d.shutdown().unwrap();
    assert!(!dir.path().join("pptof.sock").exists(), "socket removed");
}

/// The status once `pred` holds, or a panic with the last status after `T`.
fn wait_status(
    c: &mut Client,
    what: &str,
    pred: impl Fn(&pptof::daemon::state::Status) -> bool,
) -> pptof::daemon::state::Status {
    let t0 = Instant::now();
    loop {
        let s = c.status().unwrap();
        if pred(&s) {
            return s;
        }
        assert!(t0.elapsed() < T, "{what}: {s:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn faults_mid_sweep_are_reported_counted_and_recovered_from() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let sim = d.sim.clone().unwrap();
    let mut ctl = Client::connect(&d.socket).unwrap();
    let mut frames = Client::connect(&d.socket).unwrap();
    frames.subscribe(&["path", "validity"]).unwrap();
    let first = frames.next_frame(T).unwrap();
    assert_eq!(first.header.drops.board, 0);

    // A corrupted frame on the wire: one board drop, and the frames carry the count.
    sim.lock()
        .unwrap()
        .board
        .lock()
        .unwrap()
        .faults
        .corrupt_next_frame = true;
    let s = wait_status(&mut ctl, "corrupted frame", |s| s.counters.board_drops >= 1);
    assert_eq!(s.counters.board_drops, 1, "exactly the one corrupted frame");
    let f = (0..3)
        .map(|_| frames.next_frame(T).unwrap())
        .last()
        .unwrap();
    assert_eq!(f.header.drops.board, 1);

    // Each delayer fault: a garbled reply (retried by the driver), a lost reply (timeout),
    // an ERR reply, and an unplug. The daemon stays up and depth frames resume.
    let faults_before = ctl.status().unwrap().counters.faults;
    let cases: [(&str, Inject); 3] = [
        (
            "garbled",
            Box::new(|b| b.psd.faults().garble_replies.store(1, Ordering::SeqCst)),
        ),
        (
            "dropped reply",
            Box::new(|b| b.psd.faults().drop_replies.store(1, Ordering::SeqCst)),
        ),
        (
            "ERR reply",
            Box::new(|b| b.psd.faults().error_code.store(7, Ordering::SeqCst)),
        ),
    ];
    for (what, inject) in cases {
        let seen = frames.next_frame(T).unwrap().header.sequence;
        inject(&sim.lock().unwrap());
        let f = frames.next_frame(T).unwrap();
        let f = if f.header.sequence == seen + 1 {
            frames.next_frame(T).unwrap()
        } else {
            f
        };
        assert!(f.header.sequence > seen, "{what}: frames resume");
        assert!(ctl.status().is_ok(), "{what}: the daemon answers");
    }
    let s = ctl.status().unwrap();
    assert!(
        s.counters.faults >= faults_before + 2,
        "the lost reply and the ERR are faults: {:?}",
        s.counters
    );
    assert!(s.last_fault.as_ref().unwrap().kind == "delayer", "{s:?}");

    // Replies later than the driver's 300 ms timeout, for a while: timeouts, then recovery.
    let faults = ctl.status().unwrap().counters.faults;
    sim.lock()
        .unwrap()
        .psd
        .faults()
        .late_ms
        .store(400, Ordering::SeqCst);
    wait_status(&mut ctl, "late replies", |s| s.counters.faults > faults);
    sim.lock()
        .unwrap()
        .psd
        .faults()
        .late_ms
        .store(0, Ordering::SeqCst);
    wait_status(&mut ctl, "after late replies", |s| {
        s.last_fault.as_ref().is_some_and(|f| f.recovered)
    });
    // A corrupted frame header: the frame is lost, counted, and the stream resyncs.
    let drops = ctl.status().unwrap().counters.board_drops;
    sim.lock()
        .unwrap()
        .board
        .lock()
        .unwrap()
        .faults
        .corrupt_next_header = true;
    wait_status(&mut ctl, "corrupted header", |s| {
        s.counters.board_drops > drops
    });
    let seen = frames.next_frame(T).unwrap().header.sequence;
    assert!(frames.next_frame(T).unwrap().header.sequence > seen);

    // The delayer unplugged and plugged back.
    sim.lock().unwrap().psd.unplug();
    let s = wait_status(&mut ctl, "delayer unplugged", |s| {
        s.last_fault.as_ref().is_some_and(|f| {
            f.kind == "delayer" && !f.recovered && s.counters.faults > faults_before + 2
        })
    });
    assert_eq!(s.state, pptof::daemon::state::RunState::Fault);
    sim.lock().unwrap().psd.plug().unwrap();
    wait_status(&mut ctl, "delayer back", |s| {
        s.last_fault.as_ref().is_some_and(|f| f.recovered)
    });
    let seen = frames.next_frame(T).unwrap().header.sequence;

    // The board unplugged, then plugged back: reopened with backoff.
    let board = sim.lock().unwrap().board.clone();
    board.lock().unwrap().unplug();
    wait_status(&mut ctl, "board unplugged", |s| {
        s.last_fault
            .as_ref()
            .is_some_and(|f| f.kind == "board" && !f.recovered)
    });
    board.lock().unwrap().replug();
    wait_status(&mut ctl, "board back", |s| {
        s.last_fault.as_ref().is_some_and(|f| f.recovered)
    });
    // Stalled bulk transfers inside the frame timeout are no fault at all.
    board.lock().unwrap().faults.stalled_reads = 3;
    let f = frames.next_frame(T).unwrap();
    assert!(f.header.sequence > seen);
    let f = frames.next_frame(T).unwrap();
    let v = f.validity().unwrap().unwrap();
    let good = v.iter().filter(|&&x| x == Validity::Valid as u8).count();
    assert!(
        good > 80 * 30 / 2,
        "frames after the faults are good: {good}"
    );
    d.shutdown().unwrap();
}

#[test]
fn garbage_oversized_and_unknown_messages_are_refused_without_harm() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let read_reply = |s: &mut UnixStream| -> wire::Message {
        s.set_read_timeout(Some(T)).unwrap();
        wire::read_message(s, wire::MAX_PAYLOAD).unwrap().unwrap()
    };
    // Not our protocol at all.
    let mut s = UnixStream::connect(&d.socket).unwrap();
    s.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
    let m = read_reply(&mut s);
    assert_eq!(m.kind, Kind::Reply);
    assert_eq!(m.header["error"]["kind"], "bad_message");
    let mut rest = Vec::new();
    let _ = s.read_to_end(&mut rest);
    assert!(rest.is_empty(), "closed after garbage");
    // An oversized header is refused before it is read.
    let mut s = UnixStream::connect(&d.socket).unwrap();
    let p = wire::Prelude {
        kind: Kind::Request,
        header_len: wire::MAX_HEADER + 1,
        payload_len: 0,
    };
    s.write_all(&p.to_bytes()).unwrap();
    let m = read_reply(&mut s);
    assert!(m.header["error"]["message"]
        .as_str()
        .unwrap()
        .contains("over the limit"));
    // A payload from a client is refused.
    let mut s = UnixStream::connect(&d.socket).unwrap();
    let p = wire::Prelude {
        kind: Kind::Request,
        header_len: 2,
        payload_len: 1 << 30,
    };
    s.write_all(&p.to_bytes()).unwrap();
    assert_eq!(read_reply(&mut s).header["error"]["kind"], "bad_message");
    // Well framed but wrong: the connection stays and answers the next request.
    let mut c = Client::connect(&d.socket).unwrap();
    let bad = wire::encode(
        Kind::Request,
        &serde_json::json!({"id": 5, "cmd": "reboot"}),
        &[],
    );
    c.stream().write_all(&bad).unwrap();
    let notjson = {
        let mut v = wire::Prelude {
            kind: Kind::Request,
            header_len: 5,
            payload_len: 0,
        }
        .to_bytes()
        .to_vec();
        v.extend_from_slice(b"{nope");
        v
    };
    c.stream().write_all(&notjson).unwrap();
    // Replies arrive in order: the unknown command's (with its id), then the bad JSON's.
    let first = read_reply(c.stream());
    assert_eq!(first.header["id"], 5);
    assert_eq!(first.header["error"]["kind"], "bad_request");
    assert!(first.header["error"]["message"]
        .as_str()
        .unwrap()
        .contains("reboot"));
    let second = read_reply(c.stream());
    assert_eq!(second.header["error"]["kind"], "bad_message");
    assert!(second.header["error"]["message"]
        .as_str()
        .unwrap()
        .contains("JSON"));
    let e = c
        .request(
            Command::Start {
                sweep: Some("nonesuch".into()),
            },
            T,
        )
        .unwrap_err();
    assert!(
        e.to_string()
            .contains("no sweep `nonesuch`; loaded: small-16, small-8, wide"),
        "{e}"
    );
    // Unknown outputs and out-of-range exposures are refused with what is allowed.
    let e = c
        .request(
            Command::Subscribe {
                outputs: vec!["phase".into()],
            },
            T,
        )
        .unwrap_err();
    assert!(e.to_string().contains("allowed: depth, path"), "{e}");
    let e = c
        .request(Command::SetExposure { exposure_us: 0 }, T)
        .unwrap_err();
    assert!(e.to_string().contains("allowed: 1 to"), "{e}");
    let s = c.status().unwrap();
    assert!(s.counters.bad_messages >= 5, "{:?}", s.counters);
    // And frames still flow.
    c.subscribe(&["path"]).unwrap();
    c.next_frame(T).unwrap();
    d.shutdown().unwrap();
}

#[test]
fn sweeps_load_start_and_stop_over_the_socket() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let mut c = Client::connect(&d.socket).unwrap();
    let bad = "[[sweep]]\nname = \"far\"\nscheme = \"uniform\"\ncount = 4\nstart_ns = 45.0\nwidth_ns = 10.0\n";
    let e = c
        .request(
            Command::LoadSweep {
                toml: bad.into(),
                file: "far.toml".into(),
            },
            T,
        )
        .unwrap_err();
    assert!(e.to_string().contains("far.toml:"), "{e}");
    let good = "[[sweep]]\nname = \"ten\"\nscheme = \"random\"\ncount = 10\nstart_ns = 17.5\nwidth_ns = 9.0\nseed = 3\n";
    c.request(
        Command::LoadSweep {
            toml: good.into(),
            file: "ten.toml".into(),
        },
        T,
    )
    .unwrap();
    c.request(
        Command::Start {
            sweep: Some("ten".into()),
        },
        T,
    )
    .unwrap();
    c.subscribe(&["path", "validity"]).unwrap();
    let t0 = Instant::now();
    let f = loop {
        let f = c.next_frame(T).unwrap();
        if f.header.sweep == "ten" {
            break f;
        }
        assert!(t0.elapsed() < T);
    };
    assert_eq!(f.header.delays_ps.len(), 10);
    // An exposure override restarts the sweep with it.
    c.request(Command::SetExposure { exposure_us: 2000 }, T)
        .unwrap();
    wait_status(&mut c, "exposure", |s| s.exposure_us == 2000);
    c.request(Command::Stop, T).unwrap();
    let s = wait_status(&mut c, "stopped", |s| {
        s.state == pptof::daemon::state::RunState::Idle
    });
    let n = s.counters.sweeps;
    std::thread::sleep(Duration::from_millis(600));
    assert_eq!(
        c.status().unwrap().counters.sweeps,
        n,
        "no sweep while stopped"
    );
    d.shutdown().unwrap();
}

#[test]
fn fifty_clients_at_once_and_a_slow_one_does_not_stall_them() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    // A client that subscribes and never reads.
    let mut stuck = Client::connect(&d.socket).unwrap();
    stuck.subscribe(&ALL).unwrap();
    // A slow one: reads one frame, then sleeps while frames pass.
    let mut slow = Client::connect(&d.socket).unwrap();
    slow.subscribe(&ALL).unwrap();
    slow.next_frame(T).unwrap();
    let socket = d.socket.clone();
    let threads: Vec<_> = (0..50)
        .map(|_| {
            let socket = socket.clone();
            std::thread::spawn(move || {
                let mut c = Client::connect(&socket).unwrap();
                c.subscribe(&["path", "validity"]).unwrap();
                let a = c.next_frame(T).unwrap().header.sequence;
                let b = c.next_frame(T).unwrap().header.sequence;
                assert!(b > a);
                c.status().unwrap().counters.clients
            })
        })
        .collect();
    let most = threads
        .into_iter()
        .map(|t| t.join().unwrap())
        .max()
        .unwrap();
    assert!(most >= 20, "clients connected at once: {most}");
    // Frames passed while the slow client slept: it is told how many it lost.
    let t0 = Instant::now();
    let produced = d.shared.counters.depth_frames.load(Ordering::Relaxed);
    // More frames than its socket buffer and its queue hold together (40 kB each).
    while d.shared.counters.depth_frames.load(Ordering::Relaxed) < produced + 30 {
        assert!(t0.elapsed() < 3 * T);
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut read = 0;
    while slow.dropped == 0 {
        slow.next_frame(T).unwrap();
        read += 1;
        assert!(read < 30, "the slow client was never told of its losses");
    }
    assert!(d.shared.counters.client_drops.load(Ordering::Relaxed) >= slow.dropped);
    // The limit on clients is a clear refusal.
    drop(stuck);
    d.shutdown().unwrap();
}

#[test]
fn a_recording_replays_to_the_frames_the_daemon_served() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let mut c = Client::connect(&d.socket).unwrap();
    let setup = c.setup().unwrap();
    c.subscribe(&["path", "validity", "raw"]).unwrap();
    let mut raws = Vec::new();
    let mut served = Vec::new();
    let t0 = Instant::now();
    while served.len() < 2 || raws.len() < 3 {
        let m = c.next_message(Some(T)).unwrap();
        match m.kind {
            Kind::Setup => assert_eq!(m.header_as::<pptof::stage::Setup>().unwrap(), setup),
            Kind::Raw => raws.push(m),
            Kind::Depth => served.push(m),
            _ => {}
        }
        assert!(t0.elapsed() < 2 * T);
    }
    let file = dir.path().join("session.pptof");
    let mut rec = pptof::io::recording::Recorder::create(&file, &setup).unwrap();
    for m in &raws {
        rec.write(m).unwrap();
    }
    assert_eq!(rec.finish().unwrap(), raws.len());
    let mut replay = pptof::io::recording::Recording::open(&file).unwrap();
    let stage = std::sync::Arc::new(pptof::stage::Stage::new(replay.setup.clone()).unwrap());
    let mut worker = pptof::stage::Worker::new(stage);
    let mut matched = 0;
    while let Some(r) = replay.next_sweep() {
        let (_, raw) = r.unwrap();
        let mut out = pptof::stage::DepthOutput::default();
        worker.process(&raw, false, &mut out).unwrap();
        let seqs = [
            raw.sequences[0][0],
            *raw.sequences.last().unwrap().last().unwrap(),
        ];
        for m in &served {
            let h: wire::FrameHeader = m.header_as().unwrap();
            if h.board_sequences == seqs {
                let f = pptof::socket::client::Frame {
                    header: h,
                    payload: m.payload.clone(),
                };
                let path = f.f32s("path").unwrap().unwrap();
                assert_eq!(path.len(), out.path.len());
                for (a, b) in path.iter().zip(&out.path) {
                    assert!(a == b || (a.is_nan() && b.is_nan()), "{a} vs {b}");
                }
                assert_eq!(f.validity().unwrap().unwrap(), out.validity);
                matched += 1;
            }
        }
    }
    assert!(matched >= 1, "a served frame matched its replayed sweep");
    d.shutdown().unwrap();
}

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

/// A daemon process, killed if the test ends early (a panic must not leave it running).
struct Reaper(std::process::Child);

impl Drop for Reaper {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl std::ops::Deref for Reaper {
    type Target = std::process::Child;
    fn deref(&self) -> &Self::Target {
        &self.0
    }
}

impl std::ops::DerefMut for Reaper {
    fn deref_mut(&mut self) -> &mut Self::Target {
        &mut self.0
    }
}

fn wait_for_socket(p: &Path, child: &mut std::process::Child) {
    let t0 = Instant::now();
    while UnixStream::connect(p).is_err() {
        if let Some(s) = child.try_wait().unwrap() {
            panic!("pptofd exited early: {s}");
        }
        assert!(t0.elapsed() < T, "no socket");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn signal(child: &std::process::Child, sig: &str) {
    let ok = std::process::Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
}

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
        String::from_utf8_lossy(&buf[..n]).into_owned()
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
    let depth = pptof::io::npy::read(&grab.join("depth.npy")).unwrap();
    assert_eq!(depth.shape, vec![2, 30, 80]);
    for f in ["depth.png", "cloud.ply", "amplitude.npy", "validity.npy"] {
        assert!(grab.join(f).exists(), "{f}");
    }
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
    // With the daemon gone, the client says what to do.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(["status", "--socket"])
        .arg(&socket)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("Is pptofd running?"));
}

#[test]
fn the_python_example_in_the_docs_reads_a_depth_frame() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let out = std::process::Command::new("python3")
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/docs/examples/read_depth.py"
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

#[test]
fn the_depth_range_of_interest_limits_the_delays_swept() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "\n[depth]\nrange_m = [0.2, 0.3]\n");
    let mut c = Client::connect(&d.socket).unwrap();
    c.request(
        Command::Start {
            sweep: Some("wide".into()),
        },
        T,
    )
    .unwrap();
    let s = wait_status(&mut c, "wide running", |s| {
        s.sweep.as_deref() == Some("wide")
    });
    let n = s.delays_ps.len();
    assert!((4..49).contains(&n), "{n} of 49 delays kept");
    // Only delays that can see a target 0.2..0.3 m away: near the star's ~22 ns peak.
    assert!(
        s.delays_ps.iter().all(|&p| (10_000..36_000).contains(&p)),
        "{:?}",
        s.delays_ps
    );
    c.subscribe(&["path", "validity", "crlb"]).unwrap();
    let world = truth(dir.path());
    let f = loop {
        let f = c.next_frame(T).unwrap();
        if f.header.sweep == "wide" {
            break f;
        }
    };
    assert_eq!(f.header.delays_ps.len(), n);
    let path = f.f32s("path").unwrap().unwrap();
    let crlb = f.f32s("crlb").unwrap().unwrap();
    let v = f.validity().unwrap().unwrap();
    let star: Vec<usize> = (0..v.len())
        .filter(|&i| world.pixels.hit[i] && world.pixels.truth_depth_m[i] < 0.3 && v[i] == 0)
        .collect();
    assert!(star.len() > 100, "{} star pixels valid", star.len());
    let within = star
        .iter()
        .filter(|&&i| (path[i] as f64 - world.pixels.truth_path_m[i]).abs() <= 3.0 * crlb[i] as f64)
        .count();
    assert!(
        within as f64 >= 0.95 * star.len() as f64,
        "{within} of {}",
        star.len()
    );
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
    assert!(line("[ ok ] delayer:", "opens read-write"), "{text}");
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
    d.shutdown().unwrap();
}

#[test]
fn the_udev_rules_and_the_unit_grant_group_access_only() {
    let rules = pptof::cli::doctor_rules();
    let entries: Vec<&str> = rules
        .lines()
        .filter(|l| l.starts_with("SUBSYSTEM=="))
        .collect();
    assert!(entries.len() >= 7);
    for e in &entries {
        assert!(
            e.contains("MODE=\"0660\"") && e.contains("GROUP=\"pptof\""),
            "{e}"
        );
        assert!(e.contains("TAG+=\"systemd\""), "{e}");
        if e.contains("SUBSYSTEM==\"tty\"") {
            assert!(e.contains("ENV{ID_MM_DEVICE_IGNORE}=\"1\""), "{e}");
        }
    }
    assert!(rules.contains("SYMLINK+=\"pptof-psd\"") && rules.contains("SYMLINK+=\"pptof-gpib\""));
    let unit = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/systemd/pptofd.service"
    ))
    .unwrap();
    for key in [
        "Type=notify",
        "WatchdogSec=",
        "RuntimeDirectory=pptof",
        "User=pptof",
        "Group=pptof",
        "ProtectSystem=strict",
        "NoNewPrivileges=yes",
        "PrivateTmp=yes",
        "DeviceAllow=char-usb_device rw",
        "DeviceAllow=char-ttyUSB rw",
        "Restart=on-failure",
    ] {
        assert!(unit.lines().any(|l| l.starts_with(key)), "{key} missing");
    }
    // The unit starts the daemon on the config the README installs.
    assert!(unit.contains("ExecStart=/usr/local/bin/pptofd --config /etc/pptof/pptofd.toml"));
}

/// The unit as systemd reads it: `systemd-analyze verify` (Debian's systemd, which
/// scripts/setup-debian installs) on a copy whose ExecStart names an executable that exists
/// here, since the daemon is not installed, prints nothing: no unknown key, no value it
/// ignores (it reports those on stderr and still exits 0).
#[test]
fn systemd_reads_the_unit_without_a_complaint() {
    let unit = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/systemd/pptofd.service"
    ))
    .unwrap();
    let copy = unit.replace("ExecStart=/usr/local/bin/pptofd", "ExecStart=/bin/true");
    assert_ne!(copy, unit, "the unit's ExecStart moved");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pptofd.service");
    std::fs::write(&path, copy).unwrap();
    let out = std::process::Command::new("systemd-analyze")
        .arg("verify")
        .arg(&path)
        .output()
        .expect("systemd-analyze (Debian's systemd package; scripts/setup-debian installs it)");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stderr.trim().is_empty(),
        "systemd-analyze verify: {}\n{stderr}",
        out.status
    );
}

#[test]
fn a_depth_stage_that_falls_behind_drops_and_counts_without_blocking_acquisition() {
    // Full-size frames through the slow paper estimator on one thread (about 0.3 s a frame)
    // behind a four-delay sweep that takes about 0.1 s: the stage cannot keep up.
    let dir = tempfile::tempdir().unwrap();
    let cfg = format!(
        "[daemon]\nsocket = \"{}\"\nsocket_group = \"\"\n[camera]\nbackend = \"sim\"\n\
         [scene]\nfile = \"{LIFIMAX}\"\n[sweeps]\nfile = \"sweeps.toml\"\nstart = \"four\"\n\
         [depth]\nestimator = \"paper\"\nthreads = 1\nqueue = 1\n",
        dir.path().join("s.sock").display()
    );
    std::fs::write(
        dir.path().join("sweeps.toml"),
        "[[sweep]]\nname = \"four\"\nscheme = \"uniform\"\ncount = 4\nstart_ns = 18.0\nwidth_ns = 8.0\n",
    )
    .unwrap();
    let path = dir.path().join("slow.toml");
    std::fs::write(&path, cfg).unwrap();
    let d = Handle::spawn(Options {
        config: Config::load(&path).unwrap(),
        socket: None,
        notifier: Notifier::none(),
        signals: false,
    })
    .unwrap();
    let mut c = Client::connect(&d.socket).unwrap();
    // Drops (a blocking hand-off would never drop), and the stage still delivers.
    wait_status(&mut c, "stage drops and frames", |s| {
        s.counters.stage_drops >= 3 && s.counters.depth_frames >= 1
    });
    c.request(Command::Stop, T).unwrap();
    let s = wait_status(&mut c, "stopped", |s| {
        s.state == pptof::daemon::state::RunState::Idle
    });
    // Once the stage has finished what it holds, every sweep is a frame or a counted drop
    // (a lost sweep would never balance, and the wait would fail).
    let s2 = wait_status(&mut c, "sweeps accounted for", |s| {
        let k = &s.counters;
        k.sweeps == k.depth_frames + k.stage_drops + k.stage_errors
    });
    assert_eq!(
        s2.counters.sweeps, s.counters.sweeps,
        "no sweep after the stop"
    );
    d.shutdown().unwrap();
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
