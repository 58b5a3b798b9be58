//! Rolling sweeps: depth at the camera's frame rate instead of once per sweep.
//!
//! The acquisition cycles the delays one raw frame each (d1, d2, ..., dM, d1, ...) and
//! keeps, for every delay, its last K frames. After every raw frame, once each delay holds
//! its K, the window is a sweep like any other: per delay the mean of its K frames' A - B
//! and A + B. The means come from running sums (the newest frame added, the one it
//! replaces taken out), kept in integers, since every tap is a whole DN: the sum after a
//! million frames is the sum of its K frames exactly, never a drifted re-average.
//!
//! Each window says which raw frames it holds: every delay's board sequence numbers
//! (oldest first) and, on the board's clock, the oldest frame's exposure start and the
//! newest one's exposure end.

use super::{AcqError, Acquisition, BenchTime, RawSweep, TaggedFrame};
use crate::device::delay::DelayPs;
use crate::device::pmd::camera::Camera;
use std::time::Instant;

/// What the window keeps of each raw frame besides its taps.
#[derive(Debug, Clone, Copy, Default)]
struct Held {
    sequence: u32,
    start_us: u64,
    end_us: u64,
    exposure_us: u32,
}

/// The last K frames of every delay, and their running sums.
#[derive(Debug)]
pub struct Rolling {
    /// The delays asked for, in the order they are cycled.
    wanted: Vec<DelayPs>,
    /// Each delay's acknowledged value, as its newest frame was tagged.
    acked: Vec<DelayPs>,
    /// Frames per delay in a full window.
    k: usize,
    /// Pixels of a frame, and its size.
    n: usize,
    size: (usize, usize),
    /// The delay the next frame is captured at.
    next: usize,
    /// Per delay and slot, A - B and A + B of that frame (delay j, slot s at (j K + s) n).
    ring_diff: Vec<i32>,
    ring_sum: Vec<i32>,
    /// Per delay and slot, the pixels with a tap at full scale.
    ring_saturated: Vec<bool>,
    held: Vec<Held>,
    /// Per delay: frames held (up to K), and the slot the next one replaces.
    count: Vec<usize>,
    head: Vec<usize>,
    /// Per delay and pixel, the sums of the frames held (at most 1000 frames of 16-bit
    /// taps: within an i32, and within an f32's exact integers for up to 2048 12-bit ones).
    acc_diff: Vec<i32>,
    acc_sum: Vec<i32>,
    /// Per pixel, the frames held with a saturated tap.
    saturated: Vec<u32>,
    /// Read since the last window was taken: frames discarded, sequence gaps.
    pub(super) since: BenchTime,
    pub(super) dropped: u64,
}

impl Rolling {
    /// An empty window over `delays` (at least one), `k` frames each, of frames
    /// `width` x `height`.
    pub fn new(delays: &[DelayPs], k: usize, (width, height): (usize, usize)) -> Rolling {
        let (m, k) = (delays.len().max(1), k.max(1));
        let pixels = width * height;
        Rolling {
            wanted: delays.to_vec(),
            acked: delays.to_vec(),
            k,
            n: pixels,
            size: (width, height),
            next: 0,
            ring_diff: vec![0; m * k * pixels],
            ring_sum: vec![0; m * k * pixels],
            ring_saturated: vec![false; m * k * pixels],
            held: vec![Held::default(); m * k],
            count: vec![0; m],
            head: vec![0; m],
            acc_diff: vec![0; m * pixels],
            acc_sum: vec![0; m * pixels],
            saturated: vec![0; pixels],
            since: BenchTime::default(),
            dropped: 0,
        }
    }

    /// Bytes a window of `m` delays, `k` frames each, of `pixels` pixels holds: the
    /// memory budget's measure of a rolling sweep.
    pub fn bytes(m: usize, k: usize, pixels: usize) -> usize {
        // Two i32 planes and a flag per frame held, two i32 sums per delay, a count.
        m * k * pixels * (4 + 4 + 1) + m * pixels * 8 + pixels * 4
    }

    /// The delay the next frame is to be captured at.
    pub fn next_delay(&self) -> DelayPs {
        self.wanted[self.next]
    }

    /// Frames per delay in a full window.
    pub fn frames_per_delay(&self) -> usize {
        self.k
    }

    /// Whether every delay holds its K frames.
    pub fn full(&self) -> bool {
        self.count.iter().all(|&c| c == self.k)
    }

    /// Add `t`, the frame captured at [`Rolling::next_delay`], in place of that delay's
    /// oldest, and move on to the next delay. A tap at or above `full_scale` is saturated.
    pub fn push(&mut self, t: &TaggedFrame, full_scale: u16) {
        let (j, n) = (self.next, self.n);
        let slot = j * self.k + self.head[j];
        let full = self.count[j] == self.k;
        let ring = slot * n..(slot + 1) * n;
        let (rd, rs, rsat) = (
            &mut self.ring_diff[ring.clone()],
            &mut self.ring_sum[ring.clone()],
            &mut self.ring_saturated[ring],
        );
        let (ad, asum) = (
            &mut self.acc_diff[j * n..(j + 1) * n],
            &mut self.acc_sum[j * n..(j + 1) * n],
        );
        let taps = t.frame.tap_a.iter().zip(&t.frame.tap_b);
        for (i, (&a, &b)) in taps.enumerate().take(n) {
            let (d, s) = (a as i32 - b as i32, a as i32 + b as i32);
            let sat = a >= full_scale || b >= full_scale;
            if full {
                ad[i] -= rd[i];
                asum[i] -= rs[i];
                self.saturated[i] -= rsat[i] as u32;
            }
            rd[i] = d;
            rs[i] = s;
            rsat[i] = sat;
            ad[i] += d;
            asum[i] += s;
            self.saturated[i] += sat as u32;
        }
        self.held[slot] = Held {
            sequence: t.frame.sequence,
            start_us: t.frame.timestamp_us,
            end_us: t.frame.timestamp_us + t.frame.exposure_us as u64,
            exposure_us: t.frame.exposure_us,
        };
        self.acked[j] = t.delay;
        self.head[j] = (self.head[j] + 1) % self.k;
        if !full {
            self.count[j] += 1;
        }
        self.next = (j + 1) % self.wanted.len();
    }

    /// The window as a sweep into `out` (its buffers reused): per delay the mean of its
    /// frames, the pixels saturated in any of them, the frames' sequence numbers (oldest
    /// first), and on the board's clock the oldest exposure start and the newest end. The
    /// discards and drops counted since the last window go with it.
    pub fn window_into(&mut self, out: &mut RawSweep) {
        let (m, n) = (self.wanted.len(), self.n);
        (out.width, out.height) = self.size;
        out.delays.clear();
        out.delays.extend_from_slice(&self.acked);
        out.diff.resize(m * n, 0.0);
        out.sum.resize(m * n, 0.0);
        for j in 0..m {
            let c = self.count[j].max(1) as f32;
            let plane = j * n..(j + 1) * n;
            for (o, &a) in out.diff[plane.clone()]
                .iter_mut()
                .zip(&self.acc_diff[plane.clone()])
            {
                *o = a as f32 / c;
            }
            for (o, &a) in out.sum[plane.clone()].iter_mut().zip(&self.acc_sum[plane]) {
                *o = a as f32 / c;
            }
        }
        out.saturated.clear();
        out.saturated.extend(self.saturated.iter().map(|&s| s > 0));
        out.sequences.resize_with(m, Vec::new);
        let mut bench = BenchTime {
            first_start_us: u64::MAX,
            ..self.since
        };
        let mut newest: Option<Held> = None;
        for (j, seqs) in out.sequences.iter_mut().enumerate() {
            seqs.clear();
            let count = self.count[j];
            // Oldest first: the slot after the newest, around the ring.
            for q in 0..count {
                let s = (self.head[j] + self.k - count + q) % self.k;
                let h = self.held[j * self.k + s];
                seqs.push(h.sequence);
                bench.first_start_us = bench.first_start_us.min(h.start_us);
                if newest.is_none_or(|w| h.end_us > w.end_us) {
                    newest = Some(h);
                }
            }
        }
        bench.used = self.count.iter().sum::<usize>() as u64;
        if let Some(h) = newest {
            bench.last_end_us = h.end_us;
            bench.exposure_us = h.exposure_us;
        } else {
            bench.first_start_us = 0;
        }
        out.bench = bench;
        out.frames_dropped = std::mem::take(&mut self.dropped);
        self.since = BenchTime::default();
        out.completed = Some(Instant::now());
    }
}

impl<C: Camera> Acquisition<C> {
    /// One raw frame of a rolling sweep: captured at `r`'s next delay (set, acknowledged
    /// and settled as in a block sweep, so a frame exposed before the acknowledgement is
    /// discarded and counted) and put into the window in place of that delay's oldest.
    /// Then the following delay is set and acknowledged at once, before the caller works
    /// on the window: the change then falls in the gap before the next exposure.
    pub fn rolling_step(&mut self, r: &mut Rolling) -> Result<(), AcqError> {
        let wanted = r.next_delay();
        let full_scale = self.params.tap_full_scale;
        let mut since = std::mem::take(&mut r.since);
        let mut dropped = r.dropped;
        let mut first = since.used == 0;
        let step = self.capture_delay(wanted, 1, (&mut since, &mut first, &mut dropped), |t, _| {
            r.push(t, full_scale)
        });
        r.since = since;
        r.dropped = dropped;
        step?;
        let next = r.next_delay();
        if self.held != Some(next) {
            self.preset(next)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::pmd::protocol::RawFrame;

    fn frame(seq: u32, n: usize, seed: u64) -> TaggedFrame {
        let mut rng = pptof_base::rng::Rng::new(seed);
        let mut tap = || (rng.uniform() * 4096.0) as u16;
        let (a, b): (Vec<u16>, Vec<u16>) = (0..n).map(|_| (tap(), tap())).unzip();
        TaggedFrame {
            frame: RawFrame {
                sequence: seq,
                timestamp_us: 1_000 * seq as u64,
                flags: 0,
                width: n,
                height: 1,
                exposure_us: 500,
                tap_a: a,
                tap_b: b,
                metadata: Vec::new(),
            },
            delay: DelayPs(0),
            threshold: None,
        }
    }

    /// After many turns of the ring, every window's means are the plain means of each
    /// delay's last K frames (a slow reference recomputed from the frames themselves),
    /// its saturation the frames' own, and it names its frames oldest first.
    #[test]
    fn the_window_is_the_mean_of_each_delay_s_last_frames() {
        let (n, k) = (37, 3);
        let delays = [DelayPs(1000), DelayPs(2000), DelayPs(3000), DelayPs(4000)];
        let m = delays.len();
        let mut r = Rolling::new(&delays, k, (n, 1));
        let mut all: Vec<TaggedFrame> = Vec::new();
        let mut out = RawSweep::empty();
        for seq in 0..(m * k * 50) as u32 {
            assert_eq!(r.full(), seq as usize >= m * k, "{seq}");
            let mut f = frame(seq, n, seq as u64);
            f.delay = r.next_delay();
            r.push(&f, 4000);
            all.push(f);
            if !r.full() {
                continue;
            }
            r.window_into(&mut out);
            for j in 0..m {
                // This delay's frames: every M-th from j, the last K of them.
                let mine: Vec<&TaggedFrame> =
                    all.iter().skip(j).step_by(m).rev().take(k).rev().collect();
                let seqs: Vec<u32> = mine.iter().map(|f| f.frame.sequence).collect();
                assert_eq!(out.sequences[j], seqs);
                for i in 0..n {
                    let (d, s) = mine.iter().fold((0.0, 0.0), |(d, s), f| {
                        let (a, b) = (f.frame.tap_a[i] as f64, f.frame.tap_b[i] as f64);
                        (d + a - b, s + a + b)
                    });
                    assert_eq!(out.diff[j * n + i], d as f32 / k as f32);
                    assert_eq!(out.sum[j * n + i], s as f32 / k as f32);
                }
            }
            let window: Vec<&TaggedFrame> = all.iter().rev().take(m * k).collect();
            for i in 0..n {
                let sat = window
                    .iter()
                    .any(|f| f.frame.tap_a[i] >= 4000 || f.frame.tap_b[i] >= 4000);
                assert_eq!(out.saturated[i], sat);
            }
            let oldest = window.last().unwrap().frame.timestamp_us;
            assert_eq!(out.bench.first_start_us, oldest);
            assert_eq!(out.bench.last_end_us, 1_000 * seq as u64 + 500);
            assert_eq!(out.bench.used, (m * k) as u64);
            assert_eq!(out.delays, delays);
        }
    }
}
