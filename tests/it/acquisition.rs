//! A whole sweep on the simulated bench: the delayer and the generator over their
//! pseudo-terminals, the board over its link, the state machine per delay, and depth from
//! the assembled sweep against the scene's ground truth and the CRLB.

use hw_sim::bench::{SimBench, BAUD, GENERATOR_ADDR};
use hw_sim::scene::SceneConfig;
use hw_sim::world::World;
use pptof::acquisition::{Acquisition, AcquisitionParams, Settle, State};
use pptof::depth::frame::{DepthFrame, Estimator, Samples, Scratch, Sigma};
use pptof::depth::ml::{MlParams, MlPlan};
use pptof::depth::reference::ReferenceCurve;
use pptof::depth::Validity;
use pptof::device::delay::DelayPs;
use pptof::device::pmd::driver::PmdBoard;
use pptof::device::pmd::sim::SimLink;
use pptof::device::prologix::Prologix;
use pptof::device::psd::Psd;
use pptof::device::pulsegen::{PulseSettings, Slope, ThresholdGenerator};
use std::path::Path;
use std::sync::atomic::Ordering;

use crate::bench;
use bench::LIFIMAX;

fn bench(dir: &Path) -> SimBench {
    bench_from(dir, std::fs::read_to_string(LIFIMAX).unwrap())
}

fn bench_from(dir: &Path, scene: String) -> SimBench {
    let text = bench::small_scene(&scene);
    let world =
        World::new(SceneConfig::parse(&text, Path::new("lifimax-small.toml")).unwrap()).unwrap();
    SimBench::start(world, dir, 5).unwrap()
}

const THRESHOLD: PulseSettings = PulseSettings {
    high_v: 1.8,
    low_v: 0.0,
    width_s: 20e-9,
    slope: Slope::Positive,
};

/// The bench's delayer and board opened, the board streaming (5 ms exposure, 5 fps, the
/// external reference), after the threshold generator is set to [`THRESHOLD`] if
/// `with_generator` (which the frames are then tagged with).
fn acquisition(
    bench: &SimBench,
    with_generator: bool,
    params: AcquisitionParams,
) -> Acquisition<PmdBoard<SimLink>> {
    let mut acq = configured(bench, with_generator, params);
    acq.board.start().unwrap();
    acq
}

/// [`acquisition`] before the board's stream starts.
fn configured(
    bench: &SimBench,
    with_generator: bool,
    params: AcquisitionParams,
) -> Acquisition<PmdBoard<SimLink>> {
    if with_generator {
        let mut generator = ThresholdGenerator::Hp8112a {
            gpib: Prologix::open(&bench.gpib_path(), BAUD).unwrap(),
            addr: GENERATOR_ADDR,
        };
        generator.apply(&THRESHOLD).unwrap();
    }
    let psd = Psd::open(&bench.psd_path(), BAUD).unwrap();
    let mut board = PmdBoard::open(SimLink(bench.board.clone())).unwrap();
    board.configure(5000, 5.0, true).unwrap();
    let mut acq = Acquisition::new(psd, board, params);
    if with_generator {
        acq.threshold = Some(THRESHOLD);
    }
    acq
}

#[test]
fn a_sweep_on_the_simulated_bench_gives_depth_within_its_bounds() {
    let dir = tempfile::tempdir().unwrap();
    let bench = bench(dir.path());
    let mut acq = acquisition(&bench, true, AcquisitionParams::default());
    let delays: Vec<DelayPs> = (0..16).map(|i| DelayPs(17_500 + 600 * i)).collect();
    // A frame corrupted on the wire mid-sweep is dropped, counted and replaced.
    let sweep = {
        let first = acq.sweep(&delays[..8]).unwrap();
        bench.board.lock().unwrap().faults.corrupt_next_frame = true;
        let second = acq.sweep(&delays[8..]).unwrap();
        assert_eq!(first.frames_dropped, 0);
        assert_eq!(
            second.frames_dropped, 1,
            "the corrupted frame is a counted gap"
        );
        let mut s = first.clone();
        s.delays.extend(&second.delays);
        s.diff.extend(&second.diff);
        s.sum.extend(&second.sum);
        s
    };
    assert_eq!(
        sweep.delays, delays,
        "every frame carries the acknowledged delay"
    );
    assert_eq!(bench.psd.delay_ps(), 26_500);
    // The state machine went Set, AwaitAck, Settle, Capture, Done for every delay.
    let states: Vec<State> = acq
        .trace
        .iter()
        .filter(|(d, _)| *d == delays[3])
        .map(|(_, s)| *s)
        .collect();
    assert_eq!(
        states,
        vec![
            State::Set,
            State::AwaitAck,
            State::Settle,
            State::Capture,
            State::Done
        ]
    );
    // Depth from the sweep with the model's reference curve.
    let table = bench.world.correlation.table(-60e-9, 10e-12, 12_001);
    let reference =
        ReferenceCurve::new((0..12_001).map(|i| table.lag(i)).collect(), table.values).unwrap();
    let seconds: Vec<f64> = delays.iter().map(|d| d.seconds()).collect();
    // The bench's surfaces (the star and its backdrop) as a lab would state them: the
    // distant-hypothesis test then weighs only the paths they have.
    let params = MlParams {
        distant_false_alarm: Some(1e-6),
        distant_range_s: pptof::study::common::surface_delays(&bench.world),
        ..MlParams::default()
    };
    let est = Estimator::Ml(MlPlan::new(&reference, &seconds, &params).unwrap());
    let mut out = DepthFrame::new(80, 30);
    let mut scratch = vec![Scratch::new(&est), Scratch::new(&est)];
    est.estimate_frame(
        Samples::F32(&sweep.diff),
        None,
        Sigma::Residual,
        &mut scratch,
        &mut out,
    );
    let truth = &bench.world.pixels.truth_path_m;
    let (mut valid, mut within) = (0, 0);
    for (i, &t) in truth.iter().enumerate() {
        if out.validity[i] == Validity::Valid as u8 {
            valid += 1;
            if (out.path_m[i] - t).abs() <= 3.0 * out.crlb_m[i] {
                within += 1;
            }
        }
    }
    println!("valid {valid} of 2400, within 3 CRLB {within}");
    assert!(valid > 1500, "{valid}");
    assert!(within as f64 >= 0.97 * valid as f64, "{within} of {valid}");
}

#[test]
fn a_reused_sweep_buffer_holds_only_the_new_sweep_and_averages_right() {
    // A noiseless sensor, so every frame at one delay is the same and sweeps can be
    // compared bit for bit whichever frames they took.
    let dir = tempfile::tempdir().unwrap();
    let scene = std::fs::read_to_string(LIFIMAX)
        .unwrap()
        .replace("read_noise_e = 5.0", "read_noise_e = 0.0")
        .replace("shot_noise = true", "shot_noise = false");
    let bench = bench_from(dir.path(), scene);
    // Settling by the board's clock, so that no frame exposed before its delay (the
    // stream's first one) is averaged in.
    let mut acq = acquisition(&bench, true, AcquisitionParams::default());
    let first: Vec<DelayPs> = (0..6).map(|i| DelayPs(17_500 + 1_500 * i)).collect();
    let second: Vec<DelayPs> = (0..3).map(|i| DelayPs(20_100 + 900 * i)).collect();
    let fresh = acq.sweep(&second).unwrap();
    assert!(
        fresh.diff.iter().any(|&v| v != 0.0),
        "the scene gives signal"
    );
    // Three frames a delay into a buffer, then one a delay over fewer delays into it.
    acq.params.frames_per_delay = 3;
    let mut buf = acq.sweep(&first).unwrap();
    acq.params.frames_per_delay = 1;
    acq.sweep_into(&second, &mut buf).unwrap();
    assert_eq!(buf.delays, second);
    // The first differing value, if any (a whole plane in a failure message is unreadable).
    let differ = |a: &[f32], b: &[f32]| {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .position(|(x, y)| x.to_bits() != y.to_bits())
    };
    assert_eq!(
        differ(&buf.diff, &fresh.diff),
        None,
        "nothing of the first sweep left"
    );
    assert_eq!(differ(&buf.sum, &fresh.sum), None);
    assert_eq!(buf.saturated, fresh.saturated);
    // Two identical frames averaged are the frame itself, exactly.
    acq.params.frames_per_delay = 2;
    acq.sweep_into(&second, &mut buf).unwrap();
    assert_eq!(
        differ(&buf.diff, &fresh.diff),
        None,
        "the mean of two equal frames"
    );
    assert_eq!(differ(&buf.sum, &fresh.sum), None);
    assert!(buf.sequences.iter().all(|s| s.len() == 2));
    // A buffer that held a sweep four times as long gives the memory back.
    let long: Vec<DelayPs> = (0..12).map(|i| DelayPs(17_500 + 500 * i)).collect();
    acq.params.frames_per_delay = 1;
    acq.sweep_into(&long, &mut buf).unwrap();
    let n = buf.width * buf.height;
    assert!(buf.diff.capacity() >= 12 * n);
    acq.sweep_into(&second, &mut buf).unwrap();
    assert!(
        buf.diff.capacity() <= 2 * 3 * n + 4096 && buf.sum.capacity() <= 2 * 3 * n + 4096,
        "{} values held for {}",
        buf.diff.capacity(),
        3 * n
    );
    assert_eq!(differ(&buf.diff, &fresh.diff), None);
}

#[test]
fn without_the_generator_the_board_sees_no_reference_and_depth_says_no_signal() {
    let dir = tempfile::tempdir().unwrap();
    let bench = bench(dir.path());
    let mut acq = acquisition(&bench, false, AcquisitionParams::default());
    let delays: Vec<DelayPs> = (0..8).map(|i| DelayPs(17_500 + 1_200 * i)).collect();
    let sweep = acq.sweep(&delays).unwrap();
    let table = bench.world.correlation.table(-60e-9, 10e-12, 12_001);
    let reference =
        ReferenceCurve::new((0..12_001).map(|i| table.lag(i)).collect(), table.values).unwrap();
    let seconds: Vec<f64> = delays.iter().map(|d| d.seconds()).collect();
    // The bench's surfaces (the star and its backdrop) as a lab would state them: the
    // distant-hypothesis test then weighs only the paths they have.
    let params = MlParams {
        distant_false_alarm: Some(1e-6),
        distant_range_s: pptof::study::common::surface_delays(&bench.world),
        ..MlParams::default()
    };
    let est = Estimator::Ml(MlPlan::new(&reference, &seconds, &params).unwrap());
    let mut out = DepthFrame::new(80, 30);
    let mut scratch = vec![Scratch::new(&est)];
    est.estimate_frame(
        Samples::F32(&sweep.diff),
        None,
        Sigma::Residual,
        &mut scratch,
        &mut out,
    );
    // The generator's output is off at power-up: taps see no modulation, A - B is noise.
    assert!(out.valid_fraction() < 0.05, "{}", out.valid_fraction());
}

/// The noiseless bench, its delayer and board opened and configured (5 ms, 5 fps), the
/// first of `delays` preset before the stream starts, as the daemon does.
fn synced(
    dir: &Path,
    params: AcquisitionParams,
    first: DelayPs,
) -> (SimBench, Acquisition<PmdBoard<SimLink>>) {
    let scene = std::fs::read_to_string(LIFIMAX)
        .unwrap()
        .replace("read_noise_e = 5.0", "read_noise_e = 0.0")
        .replace("shot_noise = true", "shot_noise = false");
    let bench = bench_from(dir, scene);
    let mut acq = configured(&bench, true, params);
    acq.preset(first).unwrap();
    let started = std::time::Instant::now();
    acq.board.start().unwrap();
    acq.stream_started(started);
    (bench, acq)
}

fn auto_params(frames: usize) -> AcquisitionParams {
    AcquisitionParams {
        frames_per_delay: frames,
        ..AcquisitionParams::default()
    }
}

/// Settling by the board's clock (the default): a sweep of M = 4 delays x K = 3 frames on
/// the simulated board at 5 fps uses exactly 12 raw frames and discards none, its bench
/// time is 11 frame periods and one exposure, and every frame had its delay: the noiseless
/// sweep is bit for bit the one taken with a settle frame after every change (the old,
/// safe way), which took 16 frames.
#[test]
fn auto_settling_uses_every_frame_and_each_has_its_delay() {
    let delays: Vec<DelayPs> = (0..4).map(|i| DelayPs(17_500 + 2_000 * i)).collect();
    let dir = tempfile::tempdir().unwrap();
    let (_bench, mut acq) = synced(dir.path(), auto_params(3), delays[0]);
    let first = acq.sweep(&delays).unwrap();
    let again = acq.sweep(&delays).unwrap();
    for s in [&first, &again] {
        assert_eq!(
            (s.bench.used, s.bench.discarded()),
            (12, 0),
            "{:?}",
            s.bench
        );
        assert_eq!(
            s.bench.last_end_us - s.bench.first_start_us,
            11 * 200_000 + 5_000
        );
    }
    let dir2 = tempfile::tempdir().unwrap();
    let settled = AcquisitionParams {
        settle: Settle::Frames(1),
        ..auto_params(3)
    };
    let (_b2, mut old) = synced(dir2.path(), settled, delays[0]);
    let reference = old.sweep(&delays).unwrap();
    // One settle frame after each change; the first delay was preset, so no change.
    assert_eq!(
        (reference.bench.used, reference.bench.discarded_settle),
        (12, 3)
    );
    assert!(reference.diff.iter().any(|&v| v.abs() > 10.0), "signal");
    assert!(
        first.diff == reference.diff,
        "a frame of another delay was kept"
    );
    assert!(
        again.diff == reference.diff,
        "a frame of another delay was kept"
    );
}

/// A delayer that takes 250 ms over one change (past the next exposure's start, 195 ms
/// after the last one ended; the driver waits 300 ms for a reply) costs exactly that one
/// frame, counted as late. The frames kept are the right ones (the sweep equals the clean one bit for bit),
/// where keeping every frame (`settle_frames = 0`) takes the stale one and differs.
#[test]
fn a_late_acknowledgement_costs_exactly_the_frames_it_overlaps() {
    let delays: Vec<DelayPs> = (0..4).map(|i| DelayPs(17_500 + 2_000 * i)).collect();
    let dir = tempfile::tempdir().unwrap();
    let (bench, mut acq) = synced(dir.path(), auto_params(2), delays[0]);
    let clean = acq.sweep(&delays).unwrap();
    for (busy_ms, lost) in [(250, 1), (120, 0)] {
        // The next command is the first delay's set (it differs from the last delay held).
        bench
            .psd
            .faults()
            .late_once_ms
            .store(busy_ms, Ordering::SeqCst);
        let s = acq.sweep(&delays).unwrap();
        assert_eq!(
            (
                s.bench.used,
                s.bench.discarded_late,
                s.bench.discarded_settle
            ),
            (8, lost, 0),
            "{busy_ms} ms"
        );
        assert!(s.diff == clean.diff, "{busy_ms} ms: a stale frame was kept");
    }
    acq.params.settle = Settle::Frames(0);
    bench.psd.faults().late_once_ms.store(250, Ordering::SeqCst);
    let careless = acq.sweep(&delays).unwrap();
    assert_eq!(careless.bench.discarded(), 0);
    assert!(clean.diff.iter().any(|&v| v.abs() > 10.0), "signal");
    assert!(
        careless.diff != clean.diff,
        "without settling the frame exposed before the change is averaged in"
    );
}

/// A board whose clock does not run (every frame stamped 0) cannot hold a sweep up: after
/// four frames that look exposed before the acknowledgement the next is kept, so a sweep of
/// 3 delays x 2 frames ends, having discarded at most 4 frames per delay.
#[test]
fn a_board_clock_that_does_not_run_costs_at_most_four_frames_a_delay() {
    let delays: Vec<DelayPs> = (0..3).map(|i| DelayPs(17_500 + 2_000 * i)).collect();
    let dir = tempfile::tempdir().unwrap();
    let (bench, mut acq) = synced(dir.path(), auto_params(2), delays[0]);
    bench.board.lock().unwrap().faults.frozen_clock = true;
    let s = acq.sweep(&delays).unwrap();
    assert_eq!(s.bench.used, 6);
    assert!(s.bench.discarded_late <= 3 * 4, "{:?}", s.bench);
    assert!(
        s.bench.discarded_late >= 4,
        "the frozen clock is noticed: {:?}",
        s.bench
    );
}
