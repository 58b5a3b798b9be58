//! The PMD board driver against the simulated board: the wire format agrees, registers and
//! configuration verify, frames carry the delay in effect when their exposure began, and
//! every fault gives its documented outcome.

use hw_sim::instruments::pmd_board::SimBoard;
use hw_sim::instruments::psd::DelayLine;
use hw_sim::scene::SceneConfig;
use hw_sim::world::World;
use pptof::device::pmd::driver::{BoardError, PmdBoard};
use pptof::device::pmd::link::UsbError;
use pptof::device::pmd::protocol::{REG_EXPOSURE_US, REG_MODULATION};
use pptof::device::pmd::sim::SimLink;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

const BOEHLER: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/config/scenes/boehler-25cm.toml"
);

/// The Boehler bench at 64x24, noiseless, so frames are deterministic.
fn world() -> Arc<World> {
    let text = std::fs::read_to_string(BOEHLER)
        .unwrap()
        .replace("width = 640", "width = 64")
        .replace("height = 240", "height = 24")
        .replace("read_noise_e = 5.0", "read_noise_e = 0.0")
        .replace("shot_noise = true", "shot_noise = false");
    Arc::new(World::new(SceneConfig::parse(&text, Path::new("small.toml")).unwrap()).unwrap())
}

fn board() -> (
    Arc<World>,
    Arc<DelayLine>,
    Arc<Mutex<SimBoard>>,
    PmdBoard<SimLink>,
) {
    let w = world();
    let delay = Arc::new(DelayLine::new(0));
    let sim = Arc::new(Mutex::new(SimBoard::new(w.clone(), delay.clone(), 1)));
    let b = PmdBoard::open(SimLink(sim.clone())).unwrap();
    (w, delay, sim, b)
}

const FRAME: Duration = Duration::from_secs(2);

#[test]
fn info_registers_and_configuration_verify() {
    let (_w, _d, _s, mut b) = board();
    assert_eq!((b.info.protocol, b.info.width, b.info.height), (1, 64, 24));
    b.configure(5000, 5.0, true).unwrap();
    assert_eq!(b.read_register(REG_EXPOSURE_US).unwrap(), 5000);
    assert_eq!(b.read_register(REG_MODULATION).unwrap(), 1);
    assert!(matches!(
        b.configure(0, 5.0, true),
        Err(BoardError::OutOfRange { .. })
    ));
    assert!(matches!(
        b.configure(5000, 500.0, true),
        Err(BoardError::OutOfRange { .. })
    ));
    // The board refuses a register it does not have: a stall, reported.
    assert_eq!(
        b.write_register(0x1234, 1).unwrap_err(),
        BoardError::Usb(UsbError::Stall)
    );
}

#[test]
fn frames_match_the_forward_model_and_carry_the_delay_at_exposure_start() {
    let (w, delay, sim, mut b) = board();
    b.configure(5000, 5.0, true).unwrap();
    delay.set(10_000);
    b.start().unwrap();
    let f0 = b.next_frame(FRAME).unwrap();
    assert_eq!(
        (f0.sequence, f0.width, f0.height, f0.exposure_us),
        (0, 64, 24, 5000)
    );
    assert_eq!(f0.metadata[0], 0);
    // Taps as the world renders them at 10 ns (noiseless sensor, 12-bit).
    let r = w.renderer(0.0, 50e-9);
    let n = 64 * 24;
    let (mut a, mut bb) = (vec![0.0; n], vec![0.0; n]);
    w.render_taps(&r, 10e-9, &w.sensor, 0, &mut a, &mut bb);
    for i in 0..n {
        assert_eq!(f0.tap_a[i], a[i] as u16, "pixel {i}");
        assert_eq!(f0.tap_b[i], bb[i] as u16);
    }
    // Change the delay while frame 1 is on the wire: frame 1 keeps 10 ns, frame 2 has 30 ns.
    let mut buf = vec![0u8; 64];
    sim.lock().unwrap().bulk_in(0x81, &mut buf).unwrap(); // frame 1 has started
    delay.set(30_000);
    let mut resync = PmdBoard::open(SimLink(sim.clone())).unwrap();
    let f1 = resync.next_frame(FRAME).unwrap();
    let f2 = resync.next_frame(FRAME).unwrap();
    assert_eq!(
        (f1.sequence, f2.sequence),
        (2, 3),
        "frame 1 was cut by the test's read; the next whole ones"
    );
    let diff = |f: &pptof::device::pmd::protocol::RawFrame| -> i64 {
        f.tap_a
            .iter()
            .zip(&f.tap_b)
            .map(|(x, y)| *x as i64 - *y as i64)
            .sum()
    };
    assert_ne!(
        diff(&f0),
        diff(&f2),
        "a different delay gives a different correlation"
    );
    w.render_taps(&r, 30e-9, &w.sensor, 0, &mut a, &mut bb);
    assert_eq!(f2.tap_a[100], a[100] as u16);
    // The board's clock: 5 fps is 200 ms per frame.
    assert_eq!(f2.timestamp_us - f1.timestamp_us, 200_000);
}

/// The Boehler bench at `w` x `h`, noiseless.
fn world_of(w: usize, h: usize) -> Arc<World> {
    let text = std::fs::read_to_string(BOEHLER)
        .unwrap()
        .replace("width = 640", &format!("width = {w}"))
        .replace("height = 240", &format!("height = {h}"));
    Arc::new(World::new(SceneConfig::parse(&text, Path::new("sized.toml")).unwrap()).unwrap())
}

#[test]
fn frames_narrower_than_the_metadata_words_and_as_wide_as_the_protocol_allows_decode() {
    // The metadata row is one row wide (five words: sequence, exposure, temperature): a
    // frame 1, 2 or 4 pixels wide carries the words that fit (it used to panic the reader).
    for (w, h) in [(1, 3), (2, 1), (4, 2), (5, 1), (4096, 1)] {
        let world = world_of(w, h);
        let delay = Arc::new(DelayLine::new(0));
        let sim = Arc::new(Mutex::new(SimBoard::new(world, delay, 1)));
        let mut b = PmdBoard::open(SimLink(sim)).unwrap();
        b.configure(5000, 5.0, true).unwrap();
        b.start().unwrap();
        for k in 0..2u32 {
            let f = b.next_frame(FRAME).unwrap();
            assert_eq!((f.width, f.height, f.sequence), (w, h, k), "{w} x {h}");
            assert_eq!((f.tap_a.len(), f.metadata.len()), (w * h, w));
            assert_eq!(f.metadata[0], k as u16, "{w} x {h}: the sequence word");
            if w >= 3 {
                assert_eq!(f.metadata[2], 5000, "{w} x {h}: the exposure word");
            }
        }
    }
}

#[test]
fn an_injected_panic_unwinds_the_reader_and_the_board_goes_on_after_it() {
    let (_w, _d, sim, mut b) = board();
    b.configure(5000, 5.0, true).unwrap();
    b.start().unwrap();
    b.next_frame(FRAME).unwrap();
    sim.lock().unwrap().faults.panic_next_frame = true;
    let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| b.next_frame(FRAME)));
    let message = caught.unwrap_err();
    assert!(message
        .downcast_ref::<&str>()
        .is_some_and(|m| m.contains("injected fault")));
    // The board's lock is poisoned by the unwind; the link goes on, and so do frames.
    let mut again = PmdBoard::open(SimLink(sim.clone())).unwrap();
    again.configure(5000, 5.0, true).unwrap();
    again.start().unwrap();
    assert!(again.next_frame(FRAME).is_ok());
}

#[test]
fn stalls_corruption_and_unplug() {
    let (_w, _d, sim, mut b) = board();
    b.configure(5000, 5.0, true).unwrap();
    b.start().unwrap();
    // A few stalled transfers are waited out.
    sim.lock().unwrap().faults.stalled_reads = 3;
    assert_eq!(b.next_frame(FRAME).unwrap().sequence, 0);
    // A stall longer than the caller's patience is an error, not a hang.
    sim.lock().unwrap().faults.stalled_reads = u32::MAX;
    let t = std::time::Instant::now();
    assert!(matches!(
        b.next_frame(Duration::from_millis(300)),
        Err(BoardError::NoFrame(_))
    ));
    assert!(t.elapsed() < Duration::from_secs(1));
    sim.lock().unwrap().faults.stalled_reads = 0;
    // Corrupted frames are counted, and the stream goes on.
    sim.lock().unwrap().faults.corrupt_next_frame = true;
    let f = b.next_frame(FRAME).unwrap();
    assert_eq!(b.stats().bad_payloads, 1);
    sim.lock().unwrap().faults.corrupt_next_header = true;
    let g = b.next_frame(FRAME).unwrap();
    assert!(b.stats().bad_headers >= 1);
    assert_eq!(g.sequence, f.sequence + 2, "the corrupted frame is the gap");
    // Unplugged: every operation reports it.
    sim.lock().unwrap().unplug();
    assert_eq!(
        b.next_frame(FRAME).unwrap_err(),
        BoardError::Usb(UsbError::Disconnected)
    );
    assert!(PmdBoard::open(SimLink(sim.clone())).is_err());
    // Replugged: opened again and streaming again without a restart.
    sim.lock().unwrap().replug();
    let mut b = PmdBoard::open(SimLink(sim.clone())).unwrap();
    b.configure(5000, 5.0, true).unwrap();
    b.start().unwrap();
    assert!(b.next_frame(FRAME).is_ok());
}

#[test]
fn board_list_finds_none_here_and_says_so() {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(["board", "--list"])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    let err = String::from_utf8_lossy(&o.stderr);
    // This machine has no USB bus: none found is a normal answer (or, where libusb cannot
    // start at all, a clear message), never a panic.
    assert!(
        o.status.code() == Some(0) || o.status.code() == Some(1),
        "{err}"
    );
    assert!(
        out.contains("no PMD board found")
            || err.contains("USB is not available")
            || out.contains("/dev/bus/usb"),
        "{out}{err}"
    );
}

#[test]
fn the_board_sees_the_reference_only_while_the_generator_provides_it() {
    use hw_sim::instruments::prologix::PrologixSim;
    use pptof::device::prologix::{Prologix, BAUD};
    use pptof::device::pulsegen::{PulseSettings, Slope, ThresholdGenerator};
    let dir = tempfile::tempdir().unwrap();
    let gpib_sim = PrologixSim::spawn(&dir.path().join("gpib"), 10).unwrap();
    let (_w, delay, sim, mut b) = board();
    sim.lock()
        .unwrap()
        .set_reference_gate(Arc::new(gpib_sim.reference_ok(10)));
    delay.set(20_000);
    b.configure(5000, 5.0, true).unwrap();
    b.start().unwrap();
    let correlation = |f: &pptof::device::pmd::protocol::RawFrame| -> i64 {
        f.tap_a
            .iter()
            .zip(&f.tap_b)
            .map(|(x, y)| *x as i64 - *y as i64)
            .sum()
    };
    // Power-up state: output disabled, so no reference: both taps equal.
    let dark = b.next_frame(FRAME).unwrap();
    assert!(
        correlation(&dark).abs() <= 64 * 24,
        "{}",
        correlation(&dark)
    );
    let mut generator = ThresholdGenerator::Hp8112a {
        gpib: Prologix::open(gpib_sim.path(), BAUD).unwrap(),
        addr: 10,
    };
    generator
        .apply(&PulseSettings {
            high_v: 1.8,
            low_v: 0.0,
            width_s: 20e-9,
            slope: Slope::Positive,
        })
        .unwrap();
    let lit = b.next_frame(FRAME).unwrap();
    assert!(correlation(&lit) > 100 * 64 * 24, "{}", correlation(&lit));
}

#[test]
fn reopening_backs_off_until_the_board_is_back_and_not_on_permission_errors() {
    use pptof::device::pmd::driver::open_with_backoff;
    let (_w, _d, sim, _b) = board();
    sim.lock().unwrap().unplug();
    let (s2, replug_after) = (
        sim.clone(),
        std::time::Instant::now() + Duration::from_millis(250),
    );
    let mut attempts = 0;
    let t = std::time::Instant::now();
    let b = open_with_backoff(
        || {
            attempts += 1;
            if std::time::Instant::now() >= replug_after {
                s2.lock().unwrap().replug();
            }
            Ok(SimLink(s2.clone()))
        },
        Duration::from_secs(5),
    )
    .unwrap();
    assert!(
        attempts >= 3 && t.elapsed() >= Duration::from_millis(250),
        "{attempts} attempts"
    );
    assert_eq!(b.info.width, 64);
    // A permission problem is reported at once, with what to do.
    let t = std::time::Instant::now();
    let e = open_with_backoff(
        || Err::<SimLink, _>(UsbError::Permission("/dev/bus/usb/003/007".into())),
        Duration::from_secs(5),
    )
    .err()
    .unwrap();
    assert!(t.elapsed() < Duration::from_millis(100));
    assert!(
        e.to_string().contains("udev/70-pptof.rules")
            && e.to_string().contains("/dev/bus/usb/003/007"),
        "{e}"
    );
    // Giving up is bounded.
    let t = std::time::Instant::now();
    assert!(open_with_backoff(
        || Err::<SimLink, _>(UsbError::NotFound("none".into())),
        Duration::from_millis(300)
    )
    .is_err());
    assert!(t.elapsed() < Duration::from_millis(700));
}

/// Paced (`[sim] realtime = true`) the board waits for each exposure to end: three frames
/// at 5 fps take at least two frame periods and one exposure; unpaced they take only the
/// time to render them. Either way their exposures start one period apart on the board's
/// clock.
#[test]
fn a_paced_board_waits_for_its_exposures_and_stamps_them_a_period_apart() {
    for paced in [true, false] {
        let (_w, _d, sim, mut b) = board();
        b.configure(5000, 5.0, true).unwrap();
        sim.lock().unwrap().set_realtime(paced);
        b.start().unwrap();
        let t0 = std::time::Instant::now();
        let f: Vec<_> = (0..3).map(|_| b.next_frame(FRAME).unwrap()).collect();
        let dt = t0.elapsed();
        for k in 1..3 {
            assert_eq!(f[k].timestamp_us - f[k - 1].timestamp_us, 200_000);
        }
        if paced {
            assert!(dt >= Duration::from_millis(405), "{dt:?}");
        } else {
            assert!(dt < Duration::from_millis(400), "{dt:?}");
        }
    }
}
