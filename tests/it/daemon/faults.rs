//! Faults injected into the simulated bench mid-sweep: reported, counted and recovered
//! from.

use super::*;

/// A daemon on the small bench in `dir` serving depth frames: the daemon, its simulated
/// bench, a control client, a client subscribed to path and validity, and its first frame.
fn serving(
    dir: &Path,
) -> (
    Handle,
    std::sync::Arc<std::sync::Mutex<hw_sim::bench::SimBench>>,
    Client,
    Client,
    pptof_client::Frame,
) {
    let d = spawn(dir, "");
    let sim = d.sim.clone().unwrap();
    let ctl = Client::connect(&d.socket).unwrap();
    let mut frames = Client::connect(&d.socket).unwrap();
    frames.subscribe(&["path", "validity"]).unwrap();
    let first = frames.next_frame(T).unwrap();
    (d, sim, ctl, frames, first)
}

#[test]
fn faults_mid_sweep_are_reported_counted_and_recovered_from() {
    let dir = tempfile::tempdir().unwrap();
    let (d, sim, mut ctl, mut frames, first) = serving(dir.path());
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
    assert!(
        s.last_fault.as_ref().unwrap().kind.as_str() == "delayer",
        "{s:?}"
    );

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
            f.kind.as_str() == "delayer" && !f.recovered && s.counters.faults > faults_before + 2
        })
    });
    assert_eq!(s.state, pptof_protocol::status::RunState::Fault);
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
            .is_some_and(|f| f.kind.as_str() == "board" && !f.recovered)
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

/// A panic in the acquisition thread (injected in the simulated board, in the middle of a
/// bulk read) is a counted fault: within a second the status says `faulted` with the
/// panic's message, the daemon answers and the watchdog's heartbeat goes on; a `sweep
/// start` reopens the board and the frames resume.
#[test]
fn a_panic_in_the_acquisition_thread_is_a_fault_the_status_names_and_a_start_recovers() {
    use pptof_protocol::status::RunState;
    let dir = tempfile::tempdir().unwrap();
    let (d, sim, mut ctl, mut frames, _) = serving(dir.path());
    let faults = ctl.status().unwrap().counters.faults;
    sim.lock()
        .unwrap()
        .board
        .lock()
        .unwrap()
        .faults
        .panic_next_frame = true;
    let injected = Instant::now();
    let s = wait_status(&mut ctl, "faulted", |s| s.state == RunState::Faulted);
    assert!(
        injected.elapsed() < Duration::from_secs(1),
        "faulted after {:?}",
        injected.elapsed()
    );
    let f = s.last_fault.as_ref().unwrap();
    assert_eq!(f.kind.as_str(), "panic");
    assert!(
        f.message.contains("the acquisition thread panicked")
            && f.message
                .contains("injected fault: the simulated board panicked"),
        "{f:?}"
    );
    assert_eq!(s.counters.faults, faults + 1);
    // The thread is alive: it answers, shows life, and is not taken for ended.
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        d.shared.heartbeat_age_ms() < 400,
        "the acquisition still beats"
    );
    assert!(!d.shared.thread_ended.load(Ordering::Acquire));
    let s = ctl.status().unwrap();
    assert_eq!(s.state, RunState::Faulted, "faulted until a start");
    ctl.request(
        Command::Start {
            sweep: Some("small-16".into()),
        },
        T,
    )
    .unwrap();
    let s = wait_status(&mut ctl, "running again", |s| {
        s.state == RunState::Running && s.counters.sweeps > 0
    });
    assert!(s.last_fault.unwrap().recovered);
    let before = frames.next_frame(T).unwrap().header.sequence;
    assert!(frames.next_frame(T).unwrap().header.sequence > before);
    d.shutdown().unwrap();
}

/// Scenes 1, 2 and 4 pixels wide run (the simulated board's metadata row is narrower than
/// its five words; it used to panic the acquisition); one 8192 wide, inside the scene's
/// limits but beyond the board's 4096-pixel frames, is refused at check-config and at
/// start alike, naming the scene file's line.
#[test]
fn every_documented_scene_width_runs_or_is_refused_cleanly() {
    use pptof_protocol::status::RunState;
    for width in [1usize, 2, 4] {
        let dir = tempfile::tempdir().unwrap();
        let cfg = bench_files(dir.path(), "");
        let scene = std::fs::read_to_string(dir.path().join("scene.toml"))
            .unwrap()
            .replace("width = 80", &format!("width = {width}"));
        std::fs::write(dir.path().join("scene.toml"), scene).unwrap();
        pptof::daemon::check(&Config::load(&cfg).unwrap()).unwrap();
        let d = spawn_file(&cfg);
        let mut c = Client::connect(&d.socket).unwrap();
        let s = wait_status(&mut c, "sweeps of a narrow scene", |s| {
            s.counters.sweeps >= 2
        });
        assert_eq!(s.state, RunState::Running, "width {width}: {s:?}");
        assert!(s.last_fault.is_none(), "width {width}: {:?}", s.last_fault);
        d.shutdown().unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    let cfg = bench_files(dir.path(), "");
    let scene = std::fs::read_to_string(dir.path().join("scene.toml"))
        .unwrap()
        .replace("width = 80", "width = 8192")
        .replace("height = 30", "height = 2");
    std::fs::write(dir.path().join("scene.toml"), scene).unwrap();
    let checked = pptof::daemon::check(&Config::load(&cfg).unwrap())
        .unwrap_err()
        .to_string();
    let started = try_spawn_file(&cfg).err().unwrap().to_string();
    assert_eq!(checked, started);
    assert!(
        checked.contains("scene.toml:")
            && checked.contains("width = 8192: the PMD board's frames are at most 4096"),
        "{checked}"
    );
}

/// `pptof grab` while the board is unplugged says the bench is at fault and why, not that
/// a sweep is running.
#[test]
fn grab_while_the_board_is_unplugged_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let mut ctl = Client::connect(&d.socket).unwrap();
    wait_status(&mut ctl, "running", |s| s.counters.sweeps > 0);
    d.sim
        .clone()
        .unwrap()
        .lock()
        .unwrap()
        .board
        .lock()
        .unwrap()
        .unplug();
    wait_status(&mut ctl, "board lost", |s| {
        s.last_fault
            .as_ref()
            .is_some_and(|f| f.kind.as_str() == "board" && !f.recovered)
    });
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(["grab", "-n", "1", "--timeout", "1.5", "--socket"])
        .arg(&d.socket)
        .arg("--out")
        .arg(dir.path().join("grab"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("its bench is at fault")
            && err.contains("board")
            && !err.contains("its sweep is running"),
        "{err}"
    );
    d.shutdown().unwrap();
}
