//! The GPIB controller and the threshold generator drivers against the simulated
//! Prologix + HP 8112A, through a pseudo-terminal.

use hw_sim::instruments::prologix::PrologixSim;
use pptof::device::prologix::{ErrorKind, Prologix, BAUD, REPLY_TIMEOUT};
use pptof::device::pulsegen::{PulseSettings, Slope, ThresholdGenerator};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

const ADDR: u8 = 10;

fn bench() -> (tempfile::TempDir, PrologixSim) {
    let dir = tempfile::tempdir().unwrap();
    let sim = PrologixSim::spawn(&dir.path().join("pptof-gpib"), ADDR).unwrap();
    (dir, sim)
}

const BENCH: PulseSettings = PulseSettings {
    high_v: 1.8,
    low_v: 0.0,
    width_s: 20e-9,
    slope: Slope::Positive,
};

#[test]
fn init_sequence_addressing_and_escaping() {
    let (_d, sim) = bench();
    let mut gpib = Prologix::open(sim.path(), BAUD).unwrap();
    assert_eq!(
        gpib.version().unwrap(),
        "Prologix GPIB-USB Controller version 6.107"
    );
    sim.with_bus(|b| {
        assert_eq!(
            (b.mode, b.auto, b.eos, b.eoi, b.eot_enable, b.read_tmo_ms),
            (1, false, 3, true, false, 50)
        );
    });
    gpib.write(ADDR, "HIL +1.80 V").unwrap();
    gpib.write(ADDR, "LOL +0.00 V").unwrap();
    assert_eq!(gpib.query(ADDR, "IHIL").unwrap(), " HIL +1.80 V");
    // The "+" arrived intact (escaped on the wire), and ++addr went out once.
    sim.with_bus(|b| {
        assert_eq!(b.received[&ADDR][0], "HIL +1.80 V");
        assert_eq!(b.addr_commands, 1);
    });
    // A leading "+" in data is escaped too, so it is not taken for a controller command.
    gpib.write(ADDR, "++ver").unwrap();
    gpib.query(ADDR, "IERR").unwrap(); // the controller has handled the line before this
    sim.with_bus(|b| {
        let r = &b.received[&ADDR];
        assert_eq!(r[r.len() - 2], "++ver");
    });
}

#[test]
fn apply_verifies_and_query_reads_back() {
    let (_d, sim) = bench();
    let gpib = Prologix::open(sim.path(), BAUD).unwrap();
    let mut generator = ThresholdGenerator::Hp8112a { gpib, addr: ADDR };
    let note = generator.apply(&BENCH).unwrap();
    assert!(note.contains("verified"), "{note}");
    assert_eq!(generator.query().unwrap(), Some(BENCH));
    sim.with_bus(|b| {
        let g = &b.generators[&ADDR];
        assert_eq!((g.mode, g.slope, g.output_disabled), (2, 1, false));
        assert!((g.values["HIL"] - 1.8).abs() < 1e-12 && g.values["LOL"] == 0.0);
    });
    let neg = PulseSettings {
        slope: Slope::Negative,
        width_s: 1e-6,
        ..BENCH
    };
    generator.apply(&neg).unwrap();
    assert_eq!(generator.query().unwrap(), Some(neg));
}

#[test]
fn refusals_errors_and_silence() {
    let (_d, sim) = bench();
    let gpib = Prologix::open(sim.path(), BAUD).unwrap();
    let mut generator = ThresholdGenerator::Hp8112a { gpib, addr: ADDR };
    // Out of the generator's range: refused before anything is sent.
    let before = sim.with_bus(|b| b.received.get(&ADDR).map_or(0, |r| r.len()));
    let e = generator
        .apply(&PulseSettings {
            high_v: 9.0,
            ..BENCH
        })
        .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::OutOfRange);
    assert_eq!(
        sim.with_bus(|b| b.received.get(&ADDR).map_or(0, |r| r.len())),
        before
    );
    // The generator's own error (set behind the driver's back): reported with IERR's code.
    sim.with_bus(|b| {
        b.generators
            .get_mut(&ADDR)
            .unwrap()
            .values
            .insert("LOL", 1.9)
    });
    let e = generator
        .apply(&PulseSettings {
            high_v: 1.5,
            low_v: 0.5,
            ..BENCH
        })
        .unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Instrument, "{e}");
    // A garbled CST is an error, and the next call works.
    sim.faults().garble_replies.store(1, Ordering::SeqCst);
    assert!(generator.query().is_err());
    assert!(generator.query().unwrap().is_some());
    // Nothing at the address: a timeout within the bound. (Ports open exclusively, by
    // flock: the generator's handle goes first. A test of this binary that starts a
    // program forks, and until the child execs it holds a copy of every descriptor, the
    // generator's too, so the lock can outlive the drop by that moment.)
    drop(generator);
    let opened = Instant::now();
    let mut gpib = loop {
        match Prologix::open(sim.path(), BAUD) {
            Ok(g) => break g,
            Err(e) if opened.elapsed() < Duration::from_secs(2) => {
                assert!(format!("{e:?}").contains("lock"), "{e:?}");
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(e) => panic!("{e:?}"),
        }
    };
    let t = Instant::now();
    assert_eq!(gpib.query(3, "CST").unwrap_err().kind(), ErrorKind::Timeout);
    assert!(t.elapsed() < REPLY_TIMEOUT * 2);
}

#[test]
fn unplug_and_replug() {
    let (_d, mut sim) = bench();
    let mut gpib = Prologix::open(sim.path(), BAUD).unwrap();
    assert!(gpib.query(ADDR, "IHIL").is_ok());
    sim.unplug();
    assert_eq!(
        gpib.query(ADDR, "IHIL").unwrap_err().kind(),
        ErrorKind::Disconnected
    );
    sim.plug().unwrap();
    assert_eq!(gpib.query(ADDR, "IHIL").unwrap(), " HIL +1.00 V");
    // The controller was re-initialised and readdressed on reopening.
    sim.with_bus(|b| assert_eq!(b.addr_commands, 2));
}

#[test]
fn manual_mode_sends_nothing_and_tells_the_operator() {
    let mut generator = ThresholdGenerator::Manual;
    let note = generator.apply(&BENCH).unwrap();
    assert!(
        note.contains("by hand") && note.contains("1.80 V") && note.contains("20.0 ns"),
        "{note}"
    );
    assert_eq!(generator.query().unwrap(), None);
    assert!(
        generator
            .apply(&PulseSettings {
                low_v: 5.0,
                ..BENCH
            })
            .is_err(),
        "still validated"
    );
}

#[test]
fn the_pulsegen_command_applies_queries_and_runs_manual() {
    let (_d, sim) = bench();
    let port = sim.path().to_str().unwrap().to_string();
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
            .arg("pulsegen")
            .args(args)
            .output()
            .unwrap()
    };
    let o = run(&[
        "--port",
        &port,
        "--gpib-addr",
        "10",
        "--model",
        "hp8112a",
        "apply",
        "--high",
        "1.8",
        "--low",
        "0",
        "--width",
        "20ns",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = run(&[
        "--port",
        &port,
        "--gpib-addr",
        "10",
        "--model",
        "hp8112a",
        "query",
    ]);
    assert_eq!(
        String::from_utf8_lossy(&o.stdout).trim(),
        "high 1.80 V, low 0.00 V, width 20.0 ns, slope Positive"
    );
    let o = run(&[
        "--manual", "apply", "--high", "1.8", "--low", "0", "--width", "20ns",
    ]);
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("by hand"));
    let o = run(&[
        "--port", &port, "apply", "--high", "9", "--low", "0", "--width", "20ns",
    ]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "out of range before anything is sent"
    );
    let o = run(&["--port", &port, "--gpib-addr", "4", "query"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("GPIB address 4"));
    let o = run(&[
        "--port", &port, "apply", "--high", "1.8", "--low", "0", "--width", "20",
    ]);
    assert_eq!(o.status.code(), Some(2), "a width without a unit");
}
