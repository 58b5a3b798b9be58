//! Acquisition: the per-delay state machine over the delayer and the board, and the sweep
//! it assembles (DESIGN.md's data flow: drivers -> acquisition -> sweep assembler).
//!
//! For each delay of a sweep: **Set** the delayer, **AwaitAck** its read-back, **Settle**
//! (discard the frames whose exposure may have begun before the acknowledgement; one by
//! default, the frame in flight), **Capture** the frames to average, each tagged with the
//! delay the delayer acknowledged and the threshold in force. A frame never carries a delay
//! that was only requested. Sequence gaps in the board's stream are counted as drops.

use crate::device::delay::DelayPs;
use crate::device::pmd::camera::Camera;
use crate::device::pmd::driver::BoardError;
use crate::device::pmd::protocol::RawFrame;
use crate::device::psd::{Psd, PsdError};
use crate::device::pulsegen::PulseSettings;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Full scale of the board's 12-bit taps: a tap at this value is saturated.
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

/// Tuning of the acquisition.
#[derive(Debug, Clone, PartialEq)]
pub struct AcquisitionParams {
    /// Frames averaged per delay (0 counts as 1).
    pub frames_per_delay: usize,
    /// Frames discarded after each acknowledged delay change.
    pub settle_frames: usize,
    /// Longest wait for one frame.
    pub frame_timeout: Duration,
}

impl Default for AcquisitionParams {
    fn default() -> Self {
        AcquisitionParams {
            frames_per_delay: 1,
            settle_frames: 1,
            frame_timeout: Duration::from_secs(2),
        }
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
        }
    }

    /// Forget the last sequence number (after the board was reopened: its count restarts).
    pub fn resync(&mut self) {
        self.last_sequence = None;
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
        self.beat();
        let f = f?;
        if let Some(last) = self.last_sequence {
            *dropped += f.sequence.wrapping_sub(last).wrapping_sub(1) as u64;
        }
        self.last_sequence = Some(f.sequence);
        Ok(f)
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
        out.saturated.clear();
        out.saturated.resize(n, false);
        out.sequences.resize_with(m, Vec::new);
        out.frames_dropped = 0;
        out.completed = None;
        let mut dropped = 0;
        for (j, &wanted) in delays.iter().enumerate() {
            let mut state = State::Set;
            let mut acked = wanted;
            out.sequences[j].clear();
            while state != State::Done {
                if self.interrupted() {
                    return Err(AcqError::Interrupted);
                }
                self.beat();
                if self.keep_trace {
                    self.trace.push((wanted, state));
                }
                state = match state {
                    State::Set => {
                        self.psd.send_delay(wanted)?;
                        State::AwaitAck
                    }
                    State::AwaitAck => {
                        acked = self.psd.acknowledge(wanted)?;
                        State::Settle
                    }
                    State::Settle => {
                        for _ in 0..self.params.settle_frames {
                            self.frame(&mut dropped)?;
                        }
                        State::Capture
                    }
                    State::Capture => {
                        let frames = self.params.frames_per_delay.max(1);
                        for k in 0..frames {
                            let f = self.frame(&mut dropped)?;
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
                            accumulate(
                                &tagged,
                                k == 0,
                                &mut out.diff[j * n..(j + 1) * n],
                                &mut out.sum[j * n..(j + 1) * n],
                                &mut out.saturated,
                            );
                            out.sequences[j].push(tagged.frame.sequence);
                        }
                        if frames > 1 {
                            let k = frames as f32;
                            for v in out.diff[j * n..(j + 1) * n]
                                .iter_mut()
                                .chain(out.sum[j * n..(j + 1) * n].iter_mut())
                            {
                                *v /= k;
                            }
                        }
                        State::Done
                    }
                    State::Done => State::Done,
                };
            }
            if self.keep_trace {
                self.trace.push((wanted, State::Done));
            }
            out.delays.push(acked);
        }
        out.frames_dropped = dropped;
        out.completed = Some(Instant::now());
        Ok(())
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
        saturated[i] |= a >= TAP_FULL_SCALE || b >= TAP_FULL_SCALE;
    }
}
