//! The depth stage allocates nothing per frame in steady state: a counting allocator
//! around the second and later sweeps through one worker, on one thread and split over
//! three (the worker's persistent helper threads).

use pptof::acquisition::RawSweep;
use pptof::device::delay::DelayPs;
use pptof::stage::{DepthOutput, Stage, Worker};
use pptof_protocol::setup::{Setup, StageEstimator};
use std::sync::atomic::Ordering;
use std::sync::Arc;

#[path = "common/counting.rs"]
mod counting;
use counting::{Counting, ALLOCS};

#[global_allocator]
static A: Counting = Counting;

/// The count is the whole process's, so the tests here take turns: one test's set-up
/// (rendering a sweep spawns threads, which allocate) must not land in another's count.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn alone() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner())
}

/// A small LiFiMAX Boehler bench: its scene file, one raw sweep of it (M = 16) and the
/// reference curve and depth offset a stage needs.
struct Small {
    scene: String,
    raw: RawSweep,
    reference: Vec<[f64; 2]>,
    depth_offset_m: f64,
}

fn small() -> Small {
    let scene = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/scenes/lifimax-25cm.toml"
    ))
    .unwrap()
    .replace("width = 640", "width = 64")
    .replace("height = 240", "height = 24")
    .replace(
        "pixel_pitch_m = [10e-6, 10e-6]",
        "pixel_pitch_m = [100e-6, 100e-6]",
    )
    .replace("transmit_power_w = 0.015", "transmit_power_w = 1.5e-4");
    let cfg = hw_sim::scene::SceneConfig::parse(&scene, std::path::Path::new("s.toml")).unwrap();
    let d_o = cfg.scene.depth_offset_m;
    let world = hw_sim::world::World::new(cfg).unwrap();
    let delays: Vec<DelayPs> = (0..16).map(|i| DelayPs(17_500 + 600 * i)).collect();
    let secs: Vec<f64> = delays.iter().map(|d| d.seconds()).collect();
    let rendered = world.sweep(&secs, hw_sim::world::Noise::Sensor, 3);
    let (w, h) = (world.pixels.width, world.pixels.height);
    let raw = RawSweep {
        delays,
        width: w,
        height: h,
        diff: rendered.diff.clone(),
        sum: rendered.sum.clone(),
        sequences: vec![vec![0]; 16],
        saturated: vec![false; w * h],
        frames_dropped: 0,
        bench: Default::default(),
        completed: None,
    };
    let t = world.correlation.table(-50e-9, 25e-12, 4001);
    let reference: Vec<[f64; 2]> = (0..4001).map(|i| [t.lag(i), t.values[i]]).collect();
    Small {
        scene,
        raw,
        reference,
        depth_offset_m: d_o,
    }
}

fn worker(b: &Small, threads: usize) -> Worker {
    masked_worker(b, threads, None)
}

fn masked_worker(b: &Small, threads: usize, mask_runs: Option<Vec<u32>>) -> Worker {
    setup_worker(b, threads, mask_runs, None)
}

fn setup_worker(
    b: &Small,
    threads: usize,
    mask_runs: Option<Vec<u32>>,
    multipath_rate: Option<f64>,
) -> Worker {
    let stage = Stage::new(Setup {
        estimator: StageEstimator::Ml,
        zero_offset: false,
        reference: b.reference.clone(),
        scene_toml: Some(b.scene.clone()),
        depth_offset_m: b.depth_offset_m,
        threads,
        // The noise model's sigma map and light test are part of the steady state.
        noise: Some(pptof::depth::noise::SensorNoise::default().into()),
        false_alarm: 1e-6,
        modulation_false_alarm: 1e-6,
        mixed_false_alarm: Some(1e-4),
        // The distant-hypothesis test over the dark box's surfaces, as config/sim.toml.
        steady_light_false_alarm: Some(1e-4),
        ambiguity_false_alarm: Some(1e-6),
        multipath_rate,
        surfaces_m: Some([0.1, 1.0]),
        mask_runs,
        camera_info: None,
        lens: None,
    })
    .unwrap();
    Worker::new(Arc::new(stage))
}

/// The pixel mask: the pixels it leaves out get code 9 ("not needed") and NaN outputs;
/// every other pixel is bit for bit what the unmasked stage gives, on one thread and on
/// three; a masked worker allocates nothing in its steady state either. The mask is a
/// checkerboard of 20-pixel squares, so whole blocks are skipped and some blocks are mixed.
#[test]
fn the_pixel_mask_leaves_pixels_out_and_changes_no_other() {
    let _turn = alone();
    let b = small();
    let (raw, w, h) = (&b.raw, b.raw.width, b.raw.height);
    let needed: Vec<bool> = (0..w * h)
        .map(|i| ((i % w) / 20 + (i / w) / 20) % 2 == 0 || (i % w) % 20 == 7)
        .collect();
    assert_eq!(
        pptof::stage::mask_from_runs(&pptof::stage::mask_runs(&needed)),
        needed
    );
    for threads in [1, 3] {
        let mut plain = DepthOutput::default();
        worker(&b, threads).process(raw, true, &mut plain).unwrap();
        let mut masked_w = masked_worker(&b, threads, Some(pptof::stage::mask_runs(&needed)));
        let mut masked = DepthOutput::default();
        masked_w.process(raw, true, &mut masked).unwrap();
        let mut left_out = 0;
        for (i, &need) in needed.iter().enumerate() {
            if need {
                assert_eq!(masked.validity[i], plain.validity[i], "pixel {i}");
                assert_eq!(
                    masked.path[i].to_bits(),
                    plain.path[i].to_bits(),
                    "pixel {i}"
                );
                assert_eq!(
                    masked.depth[i].to_bits(),
                    plain.depth[i].to_bits(),
                    "pixel {i}"
                );
                assert_eq!(
                    masked.crlb[i].to_bits(),
                    plain.crlb[i].to_bits(),
                    "pixel {i}"
                );
            } else {
                left_out += 1;
                assert_eq!(masked.validity[i], 9, "pixel {i}");
                assert!(
                    masked.path[i].is_nan() && masked.depth[i].is_nan(),
                    "pixel {i}"
                );
            }
        }
        assert!(left_out > w * h / 3, "{left_out}");
        let before = ALLOCS.load(Ordering::Relaxed);
        masked_w.process(raw, true, &mut masked).unwrap();
        assert_eq!(
            ALLOCS.load(Ordering::Relaxed) - before,
            0,
            "allocations, {threads} threads"
        );
    }
}

#[test]
fn a_worker_allocates_nothing_after_its_first_sweep() {
    let _turn = alone();
    let b = small();
    let (raw, w, h) = (&b.raw, b.raw.width, b.raw.height);
    let mut first: Option<DepthOutput> = None;
    for threads in [1, 3] {
        let mut worker = worker(&b, threads);
        let mut out = DepthOutput::default();
        worker.process(raw, true, &mut out).unwrap();
        let valid = out.validity.iter().filter(|&&v| v == 0).count();
        assert!(valid > w * h / 2, "{valid} valid");
        for _ in 0..3 {
            let before = ALLOCS.load(Ordering::Relaxed);
            worker.process(raw, true, &mut out).unwrap();
            let n = ALLOCS.load(Ordering::Relaxed) - before;
            assert_eq!(
                n, 0,
                "allocations in a steady-state sweep on {threads} threads"
            );
        }
        // Encoding for a client into its reused buffer allocates nothing either, and the
        // message decodes to the frame.
        let mut buf = Vec::new();
        out.encode(&[true; 5], 7, &mut buf);
        let before = ALLOCS.load(Ordering::Relaxed);
        buf.clear();
        out.encode(&[true; 5], 7, &mut buf);
        assert_eq!(
            ALLOCS.load(Ordering::Relaxed) - before,
            0,
            "allocations encoding"
        );
        // The server's way, the header encoded and the arrays written from the frame,
        // puts the same bytes on the wire.
        let mut parts_buf = Vec::new();
        let parts = out.encode_header(&[true; 5], 7, &mut parts_buf);
        let mut scratch = Vec::new();
        for p in parts.iter().flatten() {
            parts_buf.extend_from_slice(p.bytes(&mut scratch));
        }
        assert!(
            parts_buf == buf,
            "header + parts differ from the encoded message"
        );
        let m =
            pptof_protocol::wire::read_message(&mut &buf[..], pptof_protocol::wire::MAX_PAYLOAD)
                .unwrap()
                .unwrap();
        let frame = pptof_client::Frame {
            header: m.header_as().unwrap(),
            payload: m.payload,
        };
        assert_eq!(frame.header.drops.client, 7);
        assert_eq!(frame.header.arrays.len(), 5);
        assert_eq!(frame.validity().unwrap().unwrap(), out.validity);
        let z = frame.f32s("depth").unwrap().unwrap();
        assert!(z
            .iter()
            .zip(&out.depth)
            .all(|(a, b)| a == b || (a.is_nan() && b.is_nan())));
        // Splitting the frame over threads (each finishing the blocks it estimated:
        // wire arrays and placement) changes nothing in the result.
        match &first {
            None => first = Some(out),
            Some(f) => {
                assert_eq!(f.validity, out.validity);
                let same = |x: &[f32], y: &[f32]| {
                    x.len() == y.len()
                        && x.iter()
                            .zip(y)
                            .all(|(a, b)| a == b || (a.is_nan() && b.is_nan()))
                };
                assert!(same(&f.path, &out.path), "path on {threads} threads");
                assert!(same(&f.depth, &out.depth), "depth on {threads} threads");
                assert!(same(&f.amplitude, &out.amplitude) && same(&f.crlb, &out.crlb));
            }
        }
    }
}

#[test]
fn a_worker_prepared_for_a_sweep_neither_plans_nor_allocates_when_it_arrives() {
    let _turn = alone();
    let b = small();
    let mut ahead = worker(&b, 3);
    let mut out = DepthOutput::default();
    let size = (b.raw.width, b.raw.height);
    ahead.prepare(&b.raw.delays, size, &mut out).unwrap();
    assert_eq!(ahead.plans_built(), 1);
    // Its first sweeps then allocate nothing: plan, helpers, frame and output are ready,
    // the z-depth's array too, before anyone asks for it (as at a daemon's start) and after.
    let before = ALLOCS.load(Ordering::Relaxed);
    ahead.process(&b.raw, false, &mut out).unwrap();
    assert!(out.depth.is_empty() && out.depth_left_out);
    ahead.process(&b.raw, true, &mut out).unwrap();
    assert_eq!(
        ALLOCS.load(Ordering::Relaxed) - before,
        0,
        "the first sweeps allocated"
    );
    assert_eq!(ahead.plans_built(), 1, "the sweep re-planned");
    // The same frame as a worker that planned at the sweep.
    let mut late = worker(&b, 3);
    let mut want = DepthOutput::default();
    late.process(&b.raw, true, &mut want).unwrap();
    assert_eq!(late.plans_built(), 1);
    assert_eq!(out.validity, want.validity);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&out.path), bits(&want.path));
    assert_eq!(bits(&out.depth), bits(&want.depth));
    // A sweep whose acknowledged delays differ from the prepared ones gets its own plan.
    let mut moved = b.raw.clone();
    moved.delays[15] = DelayPs(moved.delays[15].0 + 10);
    ahead.process(&moved, true, &mut out).unwrap();
    assert_eq!(ahead.plans_built(), 2);
    assert_eq!(out.delays_ps.last(), Some(&moved.delays[15].0));
}

/// With the multipath bound on, a worker still allocates nothing after its first sweep,
/// and every frame carries the bound's counts.
#[test]
fn the_multipath_bound_allocates_nothing_in_the_steady_state() {
    let _turn = alone();
    let b = small();
    for threads in [1, 3] {
        let mut worker = setup_worker(&b, threads, None, Some(1e-3));
        let mut out = DepthOutput::default();
        worker.process(&b.raw, true, &mut out).unwrap();
        for _ in 0..2 {
            let before = ALLOCS.load(Ordering::Relaxed);
            worker.process(&b.raw, true, &mut out).unwrap();
            let n = ALLOCS.load(Ordering::Relaxed) - before;
            assert_eq!(
                n, 0,
                "allocations with the multipath bound on {threads} threads"
            );
            let [bounded, resolved] = out.multipath.expect("the bound's counts");
            let valid = out.validity.iter().filter(|&&v| v == 0).count() as u64;
            let mixed = out.validity.iter().filter(|&&v| v == 8).count() as u64;
            let met = bounded + resolved;
            assert!(
                met >= valid && met <= valid + mixed,
                "{bounded} {resolved} {valid}"
            );
        }
    }
}
