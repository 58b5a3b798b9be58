//! The delayer driver against the simulated unit, through a real pseudo-terminal, for every
//! command it sends and every fault the simulator injects.

use hw_sim::instruments::psd::PsdSim;
use pptof::device::delay::DelayPs;
use pptof::device::psd::{ErrorKind, Psd, BAUD, REPLY_TIMEOUT};
use std::sync::atomic::Ordering;
use std::time::Instant;

fn bench() -> (tempfile::TempDir, PsdSim) {
    let dir = tempfile::tempdir().unwrap();
    let sim = PsdSim::spawn(&dir.path().join("pptof-psd"), BAUD).unwrap();
    (dir, sim)
}

#[test]
fn set_get_and_max_through_the_line() {
    let (_d, sim) = bench();
    let mut psd = Psd::open(sim.path(), BAUD).unwrap();
    assert_eq!(psd.max_ps(), 50_000);
    for ps in [0, 10, 12_340, 37_500, 50_000] {
        assert_eq!(psd.set_delay(DelayPs(ps)).unwrap(), DelayPs(ps));
        assert_eq!(
            sim.delay_ps(),
            ps,
            "the unit holds what the driver acknowledged"
        );
        assert_eq!(psd.delay().unwrap(), DelayPs(ps));
    }
    assert!((psd.temperature().unwrap() - 55.0).abs() < 1e-9);
    let e = psd.set_delay(DelayPs(60_000)).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::OutOfRange);
    assert_eq!(
        e.to_string(),
        "delay 60000 ps above the unit's maximum 50000 ps"
    );
    assert_eq!(sim.delay_ps(), 50_000, "a refused set moves nothing");
}

#[test]
fn unit_errors_map_to_their_kinds() {
    let (_d, sim) = bench();
    let mut psd = Psd::open(sim.path(), BAUD).unwrap();
    // The unit's own range check (its maximum changed after the driver read it).
    sim.with_state(|s| s.max_delay_ps = 20_000);
    let e = psd.set_delay(DelayPs(30_000)).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::OutOfRange);
    assert!(e.to_string().contains("ERR7"), "{e}");
    sim.with_state(|s| s.local = true);
    let e = psd.set_delay(DelayPs(1_000)).unwrap_err();
    assert_eq!(e.kind(), ErrorKind::LocalMode);
    assert!(e.to_string().contains("local"), "{e}");
    sim.with_state(|s| s.local = false);
    sim.faults().error_code.store(1, Ordering::SeqCst);
    assert_eq!(psd.delay().unwrap_err().kind(), ErrorKind::Refused);
    assert_eq!(psd.set_delay(DelayPs(1_000)).unwrap(), DelayPs(1_000));
}

#[test]
fn a_garbled_echo_is_retried_and_two_are_an_error() {
    let (_d, sim) = bench();
    let mut psd = Psd::open(sim.path(), BAUD).unwrap();
    sim.faults().garble_replies.store(1, Ordering::SeqCst);
    assert_eq!(psd.set_delay(DelayPs(5_000)).unwrap(), DelayPs(5_000));
    sim.faults().garble_replies.store(2, Ordering::SeqCst);
    assert_eq!(psd.delay().unwrap_err().kind(), ErrorKind::Garbled);
    assert_eq!(psd.delay().unwrap(), DelayPs(5_000));
}

#[test]
fn silence_and_late_replies_time_out_within_the_bound() {
    let (_d, sim) = bench();
    let mut psd = Psd::open(sim.path(), BAUD).unwrap();
    sim.faults().drop_replies.store(1, Ordering::SeqCst);
    let t = Instant::now();
    let e = psd.delay().unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Timeout);
    assert!(t.elapsed() < REPLY_TIMEOUT * 2, "{:?}", t.elapsed());
    // A reply that arrives after the timeout is not taken for the next command's.
    sim.faults()
        .late_ms
        .store(REPLY_TIMEOUT.as_millis() as u32 + 100, Ordering::SeqCst);
    assert_eq!(psd.delay().unwrap_err().kind(), ErrorKind::Timeout);
    sim.faults().late_ms.store(0, Ordering::SeqCst);
    std::thread::sleep(std::time::Duration::from_millis(200));
    assert_eq!(psd.set_delay(DelayPs(2_500)).unwrap(), DelayPs(2_500));
}

#[test]
fn unplug_is_disconnected_and_replug_works_without_a_restart() {
    let (_d, mut sim) = bench();
    let mut psd = Psd::open(sim.path(), BAUD).unwrap();
    assert_eq!(psd.set_delay(DelayPs(7_000)).unwrap(), DelayPs(7_000));
    sim.unplug();
    let t = Instant::now();
    let e = psd.delay().unwrap_err();
    assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
    assert!(t.elapsed() < REPLY_TIMEOUT * 2);
    // Still unplugged: reopening fails, clearly.
    assert_eq!(psd.delay().unwrap_err().kind(), ErrorKind::Disconnected);
    sim.plug().unwrap();
    assert_eq!(
        psd.delay().unwrap(),
        DelayPs(7_000),
        "the unit kept its delay"
    );
    assert_eq!(psd.set_delay(DelayPs(8_000)).unwrap(), DelayPs(8_000));
}

#[test]
fn opening_a_missing_port_says_so() {
    let e = Psd::open(std::path::Path::new("/dev/pptof-no-such-port"), BAUD)
        .err()
        .unwrap();
    assert_eq!(e.kind(), ErrorKind::Disconnected);
    assert!(e.to_string().contains("/dev/pptof-no-such-port"), "{e}");
}

#[test]
fn the_psd_command_sets_gets_and_reports_unit_errors() {
    let (_d, sim) = bench();
    let port = sim.path().to_str().unwrap().to_string();
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
            .args(["psd", "--port", &port])
            .args(args)
            .output()
            .unwrap()
    };
    let o = run(&["set", "12.34ns"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(String::from_utf8_lossy(&o.stdout).trim(), "12340");
    assert_eq!(sim.delay_ps(), 12_340);
    let o = run(&["get"]);
    assert_eq!(String::from_utf8_lossy(&o.stdout).trim(), "12340");
    let o = run(&["set", "60ns"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr)
        .contains("delay 60000 ps above the unit's maximum 50000 ps"));
    let o = run(&["set", "1.234"]);
    assert_eq!(o.status.code(), Some(2), "off the 10 ps grid is bad input");
    sim.faults().drop_replies.store(10, Ordering::SeqCst);
    let t = Instant::now();
    let o = run(&["get"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("no reply"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        t.elapsed() < std::time::Duration::from_secs(2),
        "never hangs: {:?}",
        t.elapsed()
    );
}
