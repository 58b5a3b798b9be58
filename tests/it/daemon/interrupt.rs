//! A long sweep does not hold the daemon: `sweep stop` and `sweep start` take effect
//! within a second in the middle of it, SIGTERM ends the process within 2 s with the board
//! stopped, and the watchdog stays fed while it runs.

use super::*;

/// A sweep the size of the calibration (201 delays over the delayer's window) with frames
/// enough per delay that it outlasts every deadline below on the small bench, on a fast
/// machine too: at 40 frames per delay a CI machine finished it in 6.1 s, inside the
/// watchdog test's 6.5 s watch; at 400 it takes about ten times that.
const LONG: &str = r#"
[[sweep]]
name = "long"
scheme = "uniform"
count = 201
start_ns = 0.0
width_ns = 50.0
frames_per_delay = 400
repeat = 1
"#;

/// The small bench's files with the long sweep added, and the daemon starting with it.
fn long_bench(dir: &Path) -> std::path::PathBuf {
    let cfg = bench_files(dir, "");
    let sweeps = dir.join("sweeps.toml");
    let mut text = std::fs::read_to_string(&sweeps).unwrap();
    text.push_str(LONG);
    std::fs::write(&sweeps, text).unwrap();
    let c = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("start = \"small-16\"", "start = \"long\"");
    std::fs::write(&cfg, c).unwrap();
    cfg
}

fn in_process(dir: &Path) -> Handle {
    spawn_file(&long_bench(dir))
}

/// Wait until the long sweep has begun (none finished yet), then half a second into it.
fn wait_mid_sweep(c: &mut Client) {
    wait_status(c, "long sweep acquiring", |s| {
        s.sweep.as_deref() == Some("long") && s.counters.sweeps == 0
    });
    std::thread::sleep(Duration::from_millis(500));
}

/// Run `cmd` (pptofd) on the config `cfg` of [`long_bench`] and wait until its long
/// sweep is acquiring; the process and a client of it.
fn start_mid_sweep(mut cmd: std::process::Command, cfg: &Path) -> (Reaper, Client) {
    let mut child = cmd.arg("--config").arg(cfg).spawn().map(Reaper).unwrap();
    let socket = cfg.parent().unwrap().join("pptof.sock");
    wait_for_socket(&socket, &mut child);
    let mut c = Client::connect(&socket).unwrap();
    wait_mid_sweep(&mut c);
    (child, c)
}

#[test]
fn sweep_stop_in_the_middle_of_a_long_sweep_reaches_idle_within_a_second() {
    let dir = tempfile::tempdir().unwrap();
    let d = in_process(dir.path());
    let mut c = Client::connect(&d.socket).unwrap();
    wait_mid_sweep(&mut c);
    let t0 = Instant::now();
    c.request(Command::Stop, T).unwrap();
    let s = wait_status(&mut c, "idle after stop", |s| {
        s.state == pptof_protocol::status::RunState::Idle
    });
    let took = t0.elapsed();
    assert!(took < Duration::from_secs(1), "idle after {took:?}");
    assert_eq!(
        s.counters.sweeps, 0,
        "the long sweep was cut short, not finished: {s:?}"
    );
    d.shutdown().unwrap();
}

#[test]
fn sweep_start_in_the_middle_of_a_long_sweep_switches_within_a_second() {
    let dir = tempfile::tempdir().unwrap();
    let d = in_process(dir.path());
    let mut c = Client::connect(&d.socket).unwrap();
    wait_mid_sweep(&mut c);
    let mut sub = Client::connect(&d.socket).unwrap();
    sub.subscribe(&["path"]).unwrap();
    let t0 = Instant::now();
    c.request(
        Command::Start {
            sweep: Some("small-8".into()),
        },
        T,
    )
    .unwrap();
    let f = sub.next_frame(T).unwrap();
    let took = t0.elapsed();
    assert_eq!(f.header.sweep, "small-8");
    assert!(
        took < Duration::from_secs(1),
        "first small-8 frame after {took:?}"
    );
    let s = c.status().unwrap();
    assert_eq!(s.sweep.as_deref(), Some("small-8"));
    d.shutdown().unwrap();
}

#[test]
fn sigterm_in_the_middle_of_a_long_sweep_exits_within_two_seconds_with_the_board_stopped() {
    for attempt in 0..20 {
        let dir = tempfile::tempdir().unwrap();
        let cfg = long_bench(dir.path());
        let log = dir.path().join("stderr.log");
        let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_pptofd"));
        cmd.stderr(std::fs::File::create(&log).unwrap());
        let (mut child, c) = start_mid_sweep(cmd, &cfg);
        drop(c);
        let t0 = Instant::now();
        signal(&child, "-TERM");
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            assert!(t0.elapsed() < Duration::from_secs(5), "still running");
            std::thread::sleep(Duration::from_millis(10));
        };
        let took = t0.elapsed();
        let text = std::fs::read_to_string(&log).unwrap();
        assert!(status.success(), "attempt {attempt}: {status}\n{text}");
        assert!(
            took < Duration::from_secs(2),
            "attempt {attempt}: exited after {took:?}"
        );
        assert!(
            text.contains("board stopped") && !text.contains("did not stop"),
            "attempt {attempt}: {text}"
        );
    }
}

#[test]
fn the_watchdog_is_fed_at_least_every_half_interval_during_a_long_sweep() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = long_bench(dir.path());
    let notify = dir.path().join("notify.sock");
    let listener = UnixDatagram::bind(&notify).unwrap();
    listener.set_read_timeout(Some(T)).unwrap();
    let interval = Duration::from_millis(1000);
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_pptofd"));
    cmd.env("NOTIFY_SOCKET", &notify)
        .env("WATCHDOG_USEC", interval.as_micros().to_string())
        .stderr(std::process::Stdio::null());
    let (_child, mut c) = start_mid_sweep(cmd, &cfg);
    // Four watchdog intervals of the sweep (the old daemon fed it only between sweeps,
    // and stopped after 2 intervals plus 5 s without one).
    let mut buf = [0u8; 512];
    let mut last = Instant::now();
    let mut gaps = Vec::new();
    let end = Instant::now() + 4 * interval + stuck_margin();
    while Instant::now() < end {
        let n = listener.recv(&mut buf).unwrap();
        if String::from_utf8_lossy(&buf[..n]).trim_end() == "WATCHDOG=1" {
            gaps.push(last.elapsed());
            last = Instant::now();
        }
    }
    let s = c.status().unwrap();
    assert_eq!(s.counters.sweeps, 0, "the sweep ran throughout: {s:?}");
    let worst = gaps.iter().max().copied().unwrap_or_default();
    assert!(
        gaps.len() >= 8,
        "only {} notifications: {gaps:?}",
        gaps.len()
    );
    assert!(worst <= interval / 2, "a gap of {worst:?} in {gaps:?}");
}

/// Longer than the daemon's own stuck limit for the bench's frame timeout (1 s), so an
/// acquisition seen as stuck would show as a gap.
fn stuck_margin() -> Duration {
    pptof::daemon::stuck_after(Duration::from_millis(1000))
}
