//! The socket as a hostile or busy client meets it: malformed, oversized and unknown
//! messages; sweeps loaded, started and stopped; fifty clients at once and a slow one.

use super::*;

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
        s.state == pptof_protocol::status::RunState::Idle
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
fn a_subscriber_that_half_closes_keeps_its_frames() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let mut c = Client::connect(&d.socket).unwrap();
    c.subscribe(&["path"]).unwrap();
    c.stream().shutdown(std::net::Shutdown::Write).unwrap();
    for _ in 0..2 {
        let f = c.next_frame(T).unwrap();
        assert!(f.f32s("path").unwrap().is_some());
    }
    // One that half-closes without a subscription is done and let go.
    let mut idle = UnixStream::connect(&d.socket).unwrap();
    idle.shutdown(std::net::Shutdown::Write).unwrap();
    idle.set_read_timeout(Some(T)).unwrap();
    let mut rest = Vec::new();
    idle.read_to_end(&mut rest).unwrap();
    assert!(rest.is_empty());
    d.shutdown().unwrap();
}

/// A daemon whose `[daemon]` table says `keys` as well.
fn spawn_with_daemon_keys(dir: &Path, keys: &str) -> Handle {
    let path = bench_files(dir, "");
    let text = std::fs::read_to_string(&path).unwrap();
    let text = text.replace("client_queue = 2\n", &format!("client_queue = 2\n{keys}\n"));
    std::fs::write(&path, text).unwrap();
    bench::spawn_file(&path)
}

/// Slots held by clients that never ask cannot lock the operator out: with every slot
/// taken, `status` is still answered and anything else gets "busy" (never a cut socket),
/// and a client without a subscription that stays silent is let go after the idle timeout.
#[test]
fn idle_clients_cannot_lock_the_operator_out() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn_with_daemon_keys(dir.path(), "max_clients = 3\nidle_timeout_s = 1.5");
    // Three connections that send only part of a prelude hold every slot.
    let mut held: Vec<UnixStream> = (0..3)
        .map(|_| {
            let mut s = UnixStream::connect(&d.socket).unwrap();
            s.write_all(b"PP").unwrap();
            s
        })
        .collect();
    std::thread::sleep(std::time::Duration::from_millis(200));
    // Status answers at once, a start is refused with its own id: twenty times each.
    for round in 0..20 {
        let t0 = std::time::Instant::now();
        let mut c = Client::connect(&d.socket).unwrap();
        let s = c.status().unwrap();
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(1),
            "round {round}"
        );
        assert!(s.counters.clients >= 3, "{:?}", s.counters);
        let mut c = Client::connect(&d.socket).unwrap();
        let e = c
            .request(Command::Start { sweep: None }, T)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("busy") && e.contains("at most 3 clients"),
            "round {round}: {e}"
        );
    }
    // Fifty more that send half a prelude: each is answered "busy", none is cut, and
    // status still answers at once while they wait.
    let mut extra: Vec<UnixStream> = (0..50)
        .map(|_| {
            let mut s = UnixStream::connect(&d.socket).unwrap();
            s.write_all(b"P").unwrap();
            s
        })
        .collect();
    let t0 = std::time::Instant::now();
    Client::connect(&d.socket).unwrap().status().unwrap();
    assert!(t0.elapsed() < std::time::Duration::from_secs(1));
    for s in &mut extra {
        s.set_read_timeout(Some(T)).unwrap();
        let m = wire::read_message(s, wire::MAX_PAYLOAD).unwrap().unwrap();
        assert_eq!(m.header["error"]["kind"], "busy", "{:?}", m.header);
    }
    // The silent ones are told and let go after 1.5 s; their slots serve again.
    for s in &mut held {
        s.set_read_timeout(Some(T)).unwrap();
        let m = wire::read_message(s, wire::MAX_PAYLOAD).unwrap().unwrap();
        assert_eq!(m.header["error"]["kind"], "idle", "{:?}", m.header);
        let mut rest = Vec::new();
        let _ = s.read_to_end(&mut rest);
        assert!(rest.is_empty(), "closed after the idle reply");
    }
    let mut c = Client::connect(&d.socket).unwrap();
    c.request(Command::Start { sweep: None }, T).unwrap();
    d.shutdown().unwrap();
}

/// A sweep too large for `[daemon] memory_budget_mb` is refused when loaded, with its size
/// and the budget, before it can take the daemon's memory (5,001 delays took it from 92 MB
/// to 2.66 GB); one that fits loads as before, and the daemon's RSS stays put.
#[test]
fn a_sweep_beyond_the_memory_budget_is_refused_with_its_size() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn_with_daemon_keys(dir.path(), "memory_budget_mb = 64");
    let mut c = Client::connect(&d.socket).unwrap();
    let rss = || {
        let s = std::fs::read_to_string("/proc/self/status").unwrap();
        let line = s
            .lines()
            .find(|l| l.starts_with("VmRSS:"))
            .unwrap()
            .to_string();
        line.split_whitespace()
            .nth(1)
            .unwrap()
            .parse::<u64>()
            .unwrap()
    };
    let before = rss();
    // Every delay of the delayer's 10 ps grid, 0 to 50 ns: 5,001 explicit delays.
    let all: Vec<String> = (0..=5000)
        .map(|i| format!("{:.2}", i as f64 * 0.01))
        .collect();
    let huge = format!(
        "[[sweep]]\nname = \"every-10ps\"\nscheme = \"explicit\"\ndelays_ns = [{}]\n",
        all.join(", ")
    );
    let e = c
        .request(
            Command::LoadSweep {
                toml: huge,
                file: "huge.toml".into(),
            },
            T,
        )
        .unwrap_err()
        .to_string();
    // 80 x 30 pixels, 2 + 1 + 1 sweeps in flight: 5001 x 2400 x 8 x 4 bytes = 367 MB.
    assert!(
        e.contains(
            "sweep `every-10ps`: 5001 delays x 2400 pixels x 8 bytes x 4 sweeps in flight = 367 MB"
        ),
        "{e}"
    );
    assert!(
        e.contains("memory_budget_mb = 64 MB (at most 873 delays here)"),
        "{e}"
    );
    let s = c.status().unwrap();
    assert!(
        !s.sweeps.contains(&"every-10ps".to_string()),
        "{:?}",
        s.sweeps
    );
    let fits = "[[sweep]]\nname = \"two-hundred\"\nscheme = \"uniform\"\ncount = 201\nstart_ns = 0.0\nwidth_ns = 50.0\n";
    c.request(
        Command::LoadSweep {
            toml: fits.into(),
            file: "fits.toml".into(),
        },
        T,
    )
    .unwrap();
    assert!(
        rss() < before + 64 * 1024,
        "RSS grew from {before} kB to {} kB",
        rss()
    );
    d.shutdown().unwrap();
}

/// Raw subscribers hold the sweeps of their ring (`client_queue`) besides those in flight
/// (a raw subscriber that never read took the daemon from 109 to 220 MB): with one, a sweep
/// that fits only without them is refused at start, and a raw subscription is refused while
/// such a sweep runs, each with the sizes.
#[test]
fn raw_subscribers_count_against_the_memory_budget() {
    let dir = tempfile::tempdir().unwrap();
    // 80 x 30 pixels, 16 MB: at most 218 delays in flight (4 sweeps), 145 with the raw
    // ring's 2 more.
    let d = spawn_with_daemon_keys(dir.path(), "memory_budget_mb = 16");
    let mut c = Client::connect(&d.socket).unwrap();
    let big = "[[sweep]]\nname = \"two-hundred\"\nscheme = \"uniform\"\ncount = 200\nstart_ns = 0.0\nwidth_ns = 50.0\n";
    c.request(
        Command::LoadSweep {
            toml: big.into(),
            file: "big.toml".into(),
        },
        T,
    )
    .unwrap();
    let mut raw = Client::connect(&d.socket).unwrap();
    raw.subscribe(&["raw"]).unwrap();
    wait_status(&mut c, "the raw subscriber counted", |s| {
        s.counters.clients >= 2
    });
    let e = c
        .request(
            Command::Start {
                sweep: Some("two-hundred".into()),
            },
            T,
        )
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("too_large")
            && e.contains("200 delays x 2400 pixels x 8 bytes x (4 sweeps in flight + 2 held for raw subscribers) = 22 MB")
            && e.contains("at most 145 delays with raw subscribers"),
        "{e}"
    );
    raw.request(Command::Unsubscribe, T).unwrap();
    std::thread::sleep(Duration::from_millis(100));
    c.request(
        Command::Start {
            sweep: Some("two-hundred".into()),
        },
        T,
    )
    .unwrap();
    wait_status(&mut c, "the big sweep running", |s| {
        s.delays_ps.len() == 200
    });
    let e = raw.subscribe(&["raw"]).unwrap_err().to_string();
    assert!(
        e.contains("too_large") && e.contains("with a raw subscriber"),
        "{e}"
    );
    // Depth outputs are still served to the same client.
    raw.subscribe(&["path"]).unwrap();
    d.shutdown().unwrap();
}

/// A client that stops reading has its losses counted as they happen (before, only at its
/// next read: 8 counted while 152 or more were lost), and when it reads again it is told
/// exactly what was counted.
#[test]
fn a_client_that_stops_reading_has_its_losses_counted_as_they_happen() {
    let dir = tempfile::tempdir().unwrap();
    let d = spawn(dir.path(), "");
    let mut idle = Client::connect(&d.socket).unwrap();
    idle.subscribe(&ALL).unwrap();
    let mut c = Client::connect(&d.socket).unwrap();
    // Frames fill the kernel's buffer and the ring of 2, then are lost: counted while
    // the client still reads nothing.
    let s = wait_status(&mut c, "losses counted", |s| s.counters.client_drops >= 5);
    assert!(s.counters.depth_frames > s.counters.client_drops);
    c.request(Command::Stop, T).unwrap();
    wait_status(&mut c, "idle", |s| {
        s.state == pptof_protocol::status::RunState::Idle
    });
    std::thread::sleep(Duration::from_millis(300));
    let counted = c.status().unwrap().counters.client_drops;
    // Reading up, the client is told of as many as were counted.
    while idle.next_frame(Duration::from_millis(500)).is_ok() {}
    assert_eq!(idle.dropped, counted);
    assert_eq!(
        c.status().unwrap().counters.client_drops,
        counted,
        "counted once"
    );
    d.shutdown().unwrap();
}
