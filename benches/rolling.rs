//! A rolling sweep's cost per raw frame at full size (640 x 240, M = 16): the window's
//! update (the new frame in, the one it replaces out, integer running sums) and the window
//! as a sweep for the depth stage (the means per delay), with K = 1 and K = 4 frames per
//! delay. At 45 fps a raw frame comes every 22.2 ms; this plus the estimate of one depth
//! frame (`benches/depth.rs`) must fit in it for the stage to keep up.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use pptof::acquisition::{RawSweep, Rolling, TaggedFrame};
use pptof::device::delay::DelayPs;
use pptof::device::pmd::protocol::RawFrame;

const W: usize = 640;
const H: usize = 240;
const M: usize = 16;

fn frame(seq: u32) -> TaggedFrame {
    let mut rng = pptof_base::rng::Rng::new(seq as u64);
    let mut tap = || 64 + rng.below(3000) as u16;
    let (a, b): (Vec<u16>, Vec<u16>) = (0..W * H).map(|_| (tap(), tap())).unzip();
    TaggedFrame {
        frame: RawFrame {
            sequence: seq,
            timestamp_us: 22_222 * seq as u64,
            flags: 0,
            width: W,
            height: H,
            exposure_us: 5000,
            tap_a: a,
            tap_b: b,
            metadata: Vec::new(),
        },
        delay: DelayPs(0),
        threshold: None,
    }
}

fn rolling(c: &mut Criterion) {
    let delays: Vec<DelayPs> = (0..M as u32).map(|i| DelayPs(17_500 + 600 * i)).collect();
    let frames: Vec<TaggedFrame> = (0..8).map(frame).collect();
    let mut g = c.benchmark_group("rolling 640x240 M=16");
    g.sample_size(20);
    for k in [1, 4] {
        let mut r = Rolling::new(&delays, k, (W, H));
        let mut seq = 0;
        while !r.full() {
            let mut f = frames[seq % frames.len()].clone();
            f.delay = r.next_delay();
            r.push(&f, 4095);
            seq += 1;
        }
        let mut out = RawSweep::empty();
        g.bench_function(format!("push + window, K={k}"), |b| {
            b.iter(|| {
                let f = &frames[seq % frames.len()];
                seq += 1;
                r.push(f, 4095);
                r.window_into(&mut out);
                black_box(&out.diff);
            })
        });
    }
    g.finish();
}

criterion_group!(benches, rolling);
criterion_main!(benches);
