//! Acquisition: the per-delay state machine over the delayer and the board, and the sweep
//! it assembles (ARCHITECTURE.md's data flow: drivers -> acquisition -> sweep assembler).
//!
//! For each delay of a sweep: **Set** the delayer, **AwaitAck** its read-back, **Settle**
//! (discard the frames whose exposure may have begun before the acknowledgement),
//! **Capture** the frames to average, each tagged with the delay the delayer acknowledged
//! and the threshold in force. A frame never carries a delay that was only requested.
//! Sequence gaps in the board's stream are counted as drops.
//!
//! **Settling by the board's clock** ([`Settle::Auto`], the default). Every frame carries
//! its exposure start on the board's clock. The acquisition keeps the pair (arrival on the
//! host's clock, exposure end on the board's) of least difference seen since the stream
//! started: that difference is the clocks' offset plus the shortest transfer, so the
//! board's time of an acknowledgement is at most its host time mapped through that pair
//! plus the margin (a bound on the shortest transfer). A frame whose exposure began after
//! that is kept; one that began earlier is discarded and counted as late. With the delayer
//! answering in about 5 ms and 195 ms between two exposures at 5 fps, no frame is lost;
//! a reply slowed past the next exposure costs that one frame. The bound only errs towards
//! discarding: a board clock that runs slow, a buffered frame, a late reply all discard,
//! never keep. [`Settle::Frames`] discards a fixed count after every change instead.
//!
//! **Imports:** `device` and the layers below it, and `pptof-base`; nothing of the estimator,
//! the stage or the daemon (a sweep does not know where it goes).

pub use rolling::Rolling;

use crate::device::delay::DelayPs;
use crate::device::pmd::camera::Camera;
use crate::device::pmd::driver::BoardError;
use crate::device::pmd::protocol::RawFrame;
use crate::device::psd::{Psd, PsdError};
use crate::device::pulsegen::PulseSettings;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Full scale of the board's 12-bit taps: a tap at this value is saturated (the default of
/// [`AcquisitionParams::tap_full_scale`]; `[sensor] adc_bits` sets another camera's).
pub const TAP_FULL_SCALE: u16 = 4095;

/// The states of one delay's acquisition.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    Set,
    AwaitAck,
    Settle,
    Capture,
    Done,
}

/// How the frames after a delay change are judged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Settle {
    /// By the board's clock: discard only frames whose exposure may have begun before the
    /// acknowledgement; `margin` bounds the shortest transfer of a frame to the host.
    Auto { margin: Duration },
    /// Discard this many frames after every acknowledged change.
    Frames(usize),
}

/// The margin of [`Settle::Auto`] by default: a 640 x 240 frame takes about 12 ms over
/// USB 2.
pub const DEFAULT_SETTLE_MARGIN: Duration = Duration::from_millis(20);

/// Frames discarded as late after one delay change at most: the frame after them arrived
/// this many frames after the acknowledgement and is kept (a board that buffers fewer
/// frames exposed it later). Only a board clock that does not advance, or does not agree
/// with the host's, gets here; it is logged.
const MAX_LATE: u64 = 4;

/// Frames over which the clock pairing of least offset is taken: recent enough that two
/// clocks 100 ppm apart drift by under 1 ms (32 frames are 6.4 s at 5 fps).
const SYNC_WINDOW: usize = 32;

/// Tuning of the acquisition.
#[derive(Debug, Clone, PartialEq)]
pub struct AcquisitionParams {
    /// Frames averaged per delay (0 counts as 1).
    pub frames_per_delay: usize,
    /// Which frames after a delay change are discarded.
    pub settle: Settle,
    /// Longest wait for one frame.
    pub frame_timeout: Duration,
    /// A tap at or above this is saturated (the camera's ADC full scale, DN).
    pub tap_full_scale: u16,
}

impl Default for AcquisitionParams {
    fn default() -> Self {
        AcquisitionParams {
            frames_per_delay: 1,
            settle: Settle::Auto {
                margin: DEFAULT_SETTLE_MARGIN,
            },
            frame_timeout: Duration::from_secs(2),
            tap_full_scale: TAP_FULL_SCALE,
        }
    }
}

/// A sweep's raw frames and its time on the board's clock.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BenchTime {
    /// Exposure start of the sweep's first frame (kept or not), board µs.
    pub first_start_us: u64,
    /// Exposure end of its last frame, board µs.
    pub last_end_us: u64,
    /// Frames averaged into the sweep.
    pub used: u64,
    /// Frames discarded by a fixed settle count.
    pub discarded_settle: u64,
    /// Frames discarded because their exposure began before the acknowledgement.
    pub discarded_late: u64,
    /// The exposure of the sweep's last frame as the board reported it, µs (0 where it
    /// did not: a recording made before it was kept).
    pub exposure_us: u32,
}

impl BenchTime {
    /// Seconds of bench time: first exposure start to last exposure end.
    pub fn seconds(&self) -> f64 {
        self.last_end_us.saturating_sub(self.first_start_us) as f64 * 1e-6
    }

    pub fn discarded(&self) -> u64 {
        self.discarded_settle + self.discarded_late
    }
}

/// A raw frame with the state actually in effect while it was exposed.
#[derive(Debug, Clone, PartialEq)]
pub struct TaggedFrame {
    pub frame: RawFrame,
    /// The delay the delayer acknowledged before this frame's exposure.
    pub delay: DelayPs,
    /// The threshold generator's settings in force, if known.
    pub threshold: Option<PulseSettings>,
}

/// M delays' worth of frames, averaged per delay: the depth stage's input.
#[derive(Debug, Clone, PartialEq)]
pub struct RawSweep {
    pub delays: Vec<DelayPs>,
    pub width: usize,
    pub height: usize,
    /// Mean A - B per delay, M x H x W (DN).
    pub diff: Vec<f32>,
    /// Mean A + B per delay, M x H x W (DN, black level included).
    pub sum: Vec<f32>,
    /// Board sequence numbers of the frames captured, per delay.
    pub sequences: Vec<Vec<u32>>,
    /// Pixels with a saturated tap in any captured frame (H x W).
    pub saturated: Vec<bool>,
    /// Frames lost in the board's stream during this sweep (sequence gaps).
    pub frames_dropped: u64,
    /// Frames used and discarded, and the sweep's time on the board's clock.
    pub bench: BenchTime,
    /// When the sweep's last frame arrived.
    pub completed: Option<Instant>,
}

impl RawSweep {
    /// An empty sweep, to be filled by [`Acquisition::sweep_into`].
    pub fn empty() -> RawSweep {
        RawSweep {
            delays: Vec::new(),
            width: 0,
            height: 0,
            diff: Vec::new(),
            sum: Vec::new(),
            sequences: Vec::new(),
            saturated: Vec::new(),
            frames_dropped: 0,
            bench: BenchTime::default(),
            completed: None,
        }
    }
}

/// Why a sweep stopped.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AcqError {
    #[error("delayer: {0}")]
    Delayer(#[from] PsdError),
    #[error("board: {0}")]
    Board(#[from] BoardError),
    #[error("the board's frame is {got:?}, the sweep's is {want:?}")]
    FrameSize {
        want: (usize, usize),
        got: (usize, usize),
    },
    #[error("the sweep was interrupted")]
    Interrupted,
}

impl AcqError {
    /// A short name of what failed: delayer, board, frame_size, interrupted.
    pub fn kind(&self) -> &'static str {
        match self {
            AcqError::Delayer(_) => "delayer",
            AcqError::Board(_) => "board",
            AcqError::FrameSize { .. } => "frame_size",
            AcqError::Interrupted => "interrupted",
        }
    }
}

/// The acquisition over one delayer and one board.
pub struct Acquisition<C: Camera> {
    pub psd: Psd,
    pub board: C,
    pub params: AcquisitionParams,
    /// What the threshold generator was last set to (tagged on every frame).
    pub threshold: Option<PulseSettings>,
    last_sequence: Option<u32>,
    /// Every state entered, with its delay, for the log and for tests (off by default in
    /// a long-running daemon: see `keep_trace`).
    pub trace: Vec<(DelayPs, State)>,
    /// Whether `trace` is kept.
    pub keep_trace: bool,
    /// Set by another thread to abandon the sweep: checked at every state change and
    /// before every frame, so a sweep stops within one frame (or one frame timeout).
    pub interrupt: Option<Arc<AtomicBool>>,
    /// Called at every state change and every frame: the sign of life a supervisor (the
    /// daemon's watchdog) reads, so a long sweep counts as alive and a stuck one does not.
    pub progress: Option<Box<dyn FnMut() + Send>>,
    /// The (host arrival, board exposure end in µs) pairs of the last frames
    /// ([`Settle::Auto`]), newest last. A frame is judged by the pair of least offset
    /// among the frames before it (the simulated board's clock jumps ahead of the host's
    /// at every frame it makes at once; a real board's does not, and then including the
    /// frame itself would change nothing beyond the margin).
    sync: VecDeque<(Instant, u64)>,
    /// The delay the delayer acknowledged last and still holds, if known: a sweep that
    /// asks for it again changes nothing and discards nothing.
    held: Option<DelayPs>,
    /// When `held` was acknowledged.
    held_since: Instant,
    /// When the board's stream last started, if the caller said.
    stream_start: Option<Instant>,
    /// The last frame's exposure start, board µs (a clock that goes back is learnt again).
    last_start_us: Option<u64>,
}

impl<C: Camera> Acquisition<C> {
    pub fn new(psd: Psd, board: C, params: AcquisitionParams) -> Acquisition<C> {
        Acquisition {
            psd,
            board,
            params,
            threshold: None,
            last_sequence: None,
            trace: Vec::new(),
            keep_trace: true,
            interrupt: None,
            progress: None,
            sync: VecDeque::with_capacity(SYNC_WINDOW + 1),
            held: None,
            held_since: Instant::now(),
            stream_start: None,
            last_start_us: None,
        }
    }

    /// The board's stream was (re)started at `at`: as [`Acquisition::resync`], and every
    /// frame from now on was exposed after `at`, so a delay acknowledged before it needs
    /// no settling.
    pub fn stream_started(&mut self, at: Instant) {
        self.resync();
        self.stream_start = Some(at);
    }

    /// Set and acknowledge `delay` before the stream starts, so the first exposure already
    /// has it (the daemon does this before it starts the board).
    pub fn preset(&mut self, delay: DelayPs) -> Result<DelayPs, AcqError> {
        self.held = None;
        self.psd.send_delay(delay)?;
        let acked = self.psd.acknowledge(delay)?;
        self.held = Some(acked);
        self.held_since = Instant::now();
        Ok(acked)
    }

    /// Forget the last sequence number and the clock pairing (after the board was
    /// reopened or restarted: its count and maybe its clock restart).
    pub fn resync(&mut self) {
        self.last_sequence = None;
        self.sync.clear();
        self.last_start_us = None;
        self.stream_start = None;
    }

    /// Learn from a frame that arrived at `arrived`: the clock pairing of least offset.
    fn learn_clock(&mut self, f: &RawFrame, arrived: Instant) {
        if self.last_start_us.is_some_and(|t| f.timestamp_us < t) {
            // The board's clock went back (a restart): what was learnt is void.
            self.sync.clear();
        }
        self.last_start_us = Some(f.timestamp_us);
        if self.sync.len() == SYNC_WINDOW {
            self.sync.pop_front();
        }
        self.sync
            .push_back((arrived, f.timestamp_us + f.exposure_us as u64));
    }

    /// Whether frame `f` may have been exposed before the acknowledgement at `acked`.
    fn before_ack(&self, f: &RawFrame, acked: Instant, margin: Duration) -> bool {
        if self.stream_start.is_some_and(|t| acked <= t) {
            return false;
        }
        // The frames before this one (the newest pair is its own), or it alone.
        let before = self.sync.len().saturating_sub(1).max(1);
        let Some((h0, b0)) = self.sync.iter().take(before).copied().reduce(|a, b| {
            // (b.host - a.host) < (b.board - a.board): b has the smaller host-minus-board
            // offset.
            if signed_us(b.0, a.0) < b.1 as i128 - a.1 as i128 {
                b
            } else {
                a
            }
        }) else {
            return true;
        };
        let ack_board = b0 as i128 + signed_us(acked, h0) + margin.as_micros() as i128;
        (f.timestamp_us as i128) < ack_board
    }

    fn interrupted(&self) -> bool {
        self.interrupt
            .as_ref()
            .is_some_and(|f| f.load(Ordering::Acquire))
    }

    fn beat(&mut self) {
        if let Some(p) = self.progress.as_mut() {
            p();
        }
    }

    /// The next frame, counting any sequence gap before it; an interrupt asked for before
    /// the wait abandons the sweep instead.
    fn frame(&mut self, dropped: &mut u64) -> Result<RawFrame, AcqError> {
        if self.interrupted() {
            return Err(AcqError::Interrupted);
        }
        let f = self.board.next_frame(self.params.frame_timeout);
        let arrived = Instant::now();
        self.beat();
        let f = f?;
        if let Some(last) = self.last_sequence {
            *dropped += f.sequence.wrapping_sub(last).wrapping_sub(1) as u64;
        }
        self.last_sequence = Some(f.sequence);
        self.learn_clock(&f, arrived);
        Ok(f)
    }

    /// Note a frame read in this sweep on its bench clock.
    fn clock_frame(bench: &mut BenchTime, first: &mut bool, f: &RawFrame) {
        if std::mem::take(first) {
            bench.first_start_us = f.timestamp_us;
        }
        bench.last_end_us = f.timestamp_us + f.exposure_us as u64;
        bench.exposure_us = f.exposure_us;
    }

    /// One delay of a sweep: set `wanted`, await its acknowledgement, settle, and capture
    /// `frames` frames, each handed to `keep` with its index; returns the acknowledged
    /// delay. The frames read (kept or discarded) are noted in `bench`, the sequence gaps
    /// in `dropped`.
    pub(crate) fn capture_delay(
        &mut self,
        wanted: DelayPs,
        frames: usize,
        (bench, first, dropped): (&mut BenchTime, &mut bool, &mut u64),
        mut keep: impl FnMut(&TaggedFrame, usize),
    ) -> Result<DelayPs, AcqError> {
        let (w, h) = self.board.size();
        let mut state = State::Set;
        let mut acked = wanted;
        let mut acked_at = Instant::now();
        while state != State::Done {
            if self.interrupted() {
                return Err(AcqError::Interrupted);
            }
            self.beat();
            if self.keep_trace {
                self.trace.push((wanted, state));
            }
            state = match state {
                State::Set if self.held == Some(wanted) => {
                    // Held already since its acknowledgement: read back that it still is
                    // (a unit that was power-cycled holds 0), and nothing changes, so
                    // nothing settles.
                    match self.psd.acknowledge(wanted) {
                        Ok(d) => {
                            acked = d;
                            acked_at = self.held_since;
                            State::Capture
                        }
                        Err(PsdError::Mismatch { .. }) => {
                            self.held = None;
                            State::Set
                        }
                        Err(e) => {
                            self.held = None;
                            return Err(e.into());
                        }
                    }
                }
                State::Set => {
                    self.held = None;
                    self.psd.send_delay(wanted)?;
                    State::AwaitAck
                }
                State::AwaitAck => {
                    acked = self.psd.acknowledge(wanted)?;
                    acked_at = Instant::now();
                    self.held = Some(acked);
                    self.held_since = acked_at;
                    State::Settle
                }
                State::Settle => {
                    if let Settle::Frames(n) = self.params.settle {
                        for _ in 0..n {
                            let f = self.frame(dropped)?;
                            Self::clock_frame(bench, first, &f);
                            bench.discarded_settle += 1;
                        }
                    }
                    State::Capture
                }
                State::Capture => {
                    let mut late = 0;
                    for k in 0..frames {
                        let mut f = self.frame(dropped)?;
                        Self::clock_frame(bench, first, &f);
                        if let Settle::Auto { margin } = self.params.settle {
                            let before = late;
                            while late < MAX_LATE && self.before_ack(&f, acked_at, margin) {
                                bench.discarded_late += 1;
                                late += 1;
                                f = self.frame(dropped)?;
                                Self::clock_frame(bench, first, &f);
                            }
                            if late == MAX_LATE && before < MAX_LATE {
                                tracing::warn!(
                                    "{MAX_LATE} frames in a row looked exposed before the \
                                     delay's acknowledgement: the board's clock does not \
                                     advance with the host's; keeping the next frame"
                                );
                            }
                        }
                        bench.used += 1;
                        if (f.width, f.height) != (w, h) {
                            return Err(AcqError::FrameSize {
                                want: (w, h),
                                got: (f.width, f.height),
                            });
                        }
                        let tagged = TaggedFrame {
                            frame: f,
                            delay: acked,
                            threshold: self.threshold,
                        };
                        keep(&tagged, k);
                    }
                    State::Done
                }
                State::Done => State::Done,
            };
        }
        if self.keep_trace {
            self.trace.push((wanted, State::Done));
        }
        Ok(acked)
    }

    /// Run one sweep over `delays` (on the delayer's grid, validated by the caller).
    pub fn sweep(&mut self, delays: &[DelayPs]) -> Result<RawSweep, AcqError> {
        let mut out = RawSweep::empty();
        self.sweep_into(delays, &mut out)?;
        Ok(out)
    }

    /// Run one sweep into `out`, reusing its buffers (no allocation once they have the
    /// size of this board and delay count).
    pub fn sweep_into(&mut self, delays: &[DelayPs], out: &mut RawSweep) -> Result<(), AcqError> {
        let (w, h) = self.board.size();
        let n = w * h;
        let m = delays.len();
        out.width = w;
        out.height = h;
        out.delays.clear();
        // Not zeroed: each delay's first frame overwrites its planes (zeroing both, 20 MB at
        // 640x240 and M = 16, at the start of a sweep cost a core and the memory bus just
        // when the depth stage works on the sweep before).
        out.diff.resize(m * n, 0.0);
        out.sum.resize(m * n, 0.0);
        // A buffer that held a much longer sweep gives the memory back (a 201-delay
        // calibration holds 247 MB per raw sweep at 640 x 240), so a switch back to a short
        // sweep returns the daemon to its size.
        if out.diff.capacity() > 2 * m * n + 4096 {
            out.diff.shrink_to_fit();
            out.sum.shrink_to_fit();
        }
        out.saturated.clear();
        out.saturated.resize(n, false);
        out.sequences.resize_with(m, Vec::new);
        out.frames_dropped = 0;
        out.bench = BenchTime::default();
        out.completed = None;
        let mut dropped = 0;
        let mut first = true;
        let frames = self.params.frames_per_delay.max(1);
        let full_scale = self.params.tap_full_scale;
        for (j, &wanted) in delays.iter().enumerate() {
            out.sequences[j].clear();
            let (diff, sum) = (
                &mut out.diff[j * n..(j + 1) * n],
                &mut out.sum[j * n..(j + 1) * n],
            );
            let (saturated, sequences) = (&mut out.saturated, &mut out.sequences[j]);
            let acked = self.capture_delay(
                wanted,
                frames,
                (&mut out.bench, &mut first, &mut dropped),
                |tagged, k| {
                    accumulate(tagged, k == 0, diff, sum, saturated, full_scale);
                    sequences.push(tagged.frame.sequence);
                },
            )?;
            if frames > 1 {
                let k = frames as f32;
                for v in out.diff[j * n..(j + 1) * n]
                    .iter_mut()
                    .chain(out.sum[j * n..(j + 1) * n].iter_mut())
                {
                    *v /= k;
                }
            }
            out.delays.push(acked);
        }
        out.frames_dropped = dropped;
        out.completed = Some(Instant::now());
        Ok(())
    }
}

/// Microseconds from `from` to `to` on the host's clock, negative if `to` is earlier.
fn signed_us(to: Instant, from: Instant) -> i128 {
    match to.checked_duration_since(from) {
        Some(d) => d.as_micros() as i128,
        None => -(from.duration_since(to).as_micros() as i128),
    }
}

/// One frame's A - B and A + B into a delay's planes: written over whatever they held for
/// the delay's `first` frame, added for the others; saturated taps flagged.
fn accumulate(
    t: &TaggedFrame,
    first: bool,
    diff: &mut [f32],
    sum: &mut [f32],
    saturated: &mut [bool],
    full_scale: u16,
) {
    let taps = t.frame.tap_a.iter().zip(&t.frame.tap_b);
    for (i, (&a, &b)) in taps.enumerate() {
        let (d, s) = (a as f32 - b as f32, a as f32 + b as f32);
        if first {
            diff[i] = d;
            sum[i] = s;
        } else {
            diff[i] += d;
            sum[i] += s;
        }
        saturated[i] |= a >= full_scale || b >= full_scale;
    }
}

mod rolling;
