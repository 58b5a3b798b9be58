//! Tests against a real bench, with `--features hardware-tests`. Each names its device by an
//! environment variable and skips (saying so) when it is unset:
//! `PPTOF_PSD_PORT` (the delayer), `PPTOF_GPIB_PORT` and `PPTOF_GPIB_ADDR` (the threshold
//! generator), `PPTOF_PMD` (any value: the first PMD board on the USB bus), `PPTOF_V4L2`
//! (the UVC firmware's capture device, e.g. /dev/video0).
#![cfg(feature = "hardware-tests")]

use pptof::device::delay::DelayPs;

fn var(name: &str) -> Option<String> {
    let v = std::env::var(name).ok().filter(|v| !v.is_empty());
    if v.is_none() {
        eprintln!("skipped: {name} is not set");
    }
    v
}

#[test]
fn delayer_sets_and_reads_back() {
    let Some(port) = var("PPTOF_PSD_PORT") else {
        return;
    };
    let mut psd =
        pptof::device::psd::Psd::open(std::path::Path::new(&port), pptof::device::psd::BAUD)
            .unwrap();
    let keep = psd.delay().unwrap();
    for ps in [0, 10, 12_340, psd.max_ps()] {
        assert_eq!(psd.set_delay(DelayPs(ps)).unwrap(), DelayPs(ps));
    }
    psd.set_delay(keep).unwrap();
}

#[test]
fn threshold_generator_applies_and_verifies() {
    let (Some(port), Some(addr)) = (var("PPTOF_GPIB_PORT"), var("PPTOF_GPIB_ADDR")) else {
        return;
    };
    use pptof::device::pulsegen::{PulseSettings, Slope, ThresholdGenerator};
    let gpib = pptof::device::prologix::Prologix::open(
        std::path::Path::new(&port),
        pptof::device::prologix::BAUD,
    )
    .unwrap();
    let mut g = ThresholdGenerator::Hp8112a {
        gpib,
        addr: addr.parse().expect("PPTOF_GPIB_ADDR: 0-30"),
    };
    let s = PulseSettings {
        high_v: 1.8,
        low_v: 0.0,
        width_s: 20e-9,
        slope: Slope::Positive,
    };
    g.apply(&s).unwrap();
    assert_eq!(g.query().unwrap(), Some(s));
}

#[test]
fn pmd_board_streams_frames() {
    let Some(_) = var("PPTOF_PMD") else { return };
    use pptof::device::pmd::{driver::PmdBoard, usb};
    let ctx = usb::context().unwrap();
    let link = usb::RusbLink::open(&ctx, &usb::KNOWN_IDS).unwrap();
    let mut board = PmdBoard::open(link).unwrap();
    board.configure(5000, 5.0, true).unwrap();
    board.start().unwrap();
    let a = board.next_frame(std::time::Duration::from_secs(2)).unwrap();
    let b = board.next_frame(std::time::Duration::from_secs(2)).unwrap();
    assert_eq!(b.sequence, a.sequence.wrapping_add(1));
    board.stop().unwrap();
}

#[test]
fn doctor_asks_the_pmd_board_who_it_is() {
    let Some(_) = var("PPTOF_PMD") else { return };
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .arg("doctor")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.lines().any(
            |l| l.starts_with("[ ok ] PMD board") && l.contains("answers as an IRS2877C board")
        ),
        "{text}"
    );
}

#[test]
fn uvc_board_streams_frames_through_v4l2() {
    let Some(path) = var("PPTOF_V4L2") else {
        return;
    };
    let mut board = pptof::device::pmd::v4l2::V4l2Board::open(&path).unwrap();
    let a = board.next_frame(std::time::Duration::from_secs(2)).unwrap();
    let b = board.next_frame(std::time::Duration::from_secs(2)).unwrap();
    assert_eq!((a.width, a.height), (640, 240));
    assert!(b.sequence > a.sequence);
}
