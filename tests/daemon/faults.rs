//! Faults injected into the simulated bench mid-sweep: reported, counted and recovered
//! from.

use super::*;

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
