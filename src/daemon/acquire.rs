//! The acquisition thread (`pptof-acq`): runs sweeps through the per-delay state machine
//! (crate::acquisition), hands each raw sweep to the depth stage without ever waiting for
//! it (a full hand-off drops and counts), and recovers from the bench's faults: an
//! unplugged board is reopened with backoff, a delayer that timed out or garbled is
//! reconnected by its driver at the next command. Every fault is counted and reported in
//! the status; frames lost to it show up as sequence gaps (board drops).

use super::logging::{clean, now_ms};
use super::state::{fault_kind, panic_message, DaemonThread, Shared};
use super::sweeps::Sweep;
use crate::acquisition::{AcqError, Acquisition, RawSweep, Rolling};
use crate::device::delay::DelayPs;
use crate::device::pmd::camera::Camera;
use crate::device::pmd::driver::BoardError;
use crossbeam_channel::{Receiver, RecvTimeoutError, Sender};
use pptof_protocol::status::{FaultKind, RunState};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Commands to the acquisition thread.
#[derive(Debug, Clone)]
pub enum Control {
    /// Run this sweep (replacing the one running).
    Start(Sweep),
    /// Abandon the current delay and go idle.
    Stop,
    /// Exposure override, µs (takes effect at the next sweep).
    SetExposure(u32),
    /// Abandon the current delay, leave the bench safe and end the thread.
    Shutdown,
}

/// What the acquisition sends the depth stage.
#[derive(Debug)]
pub enum ToStage {
    /// A raw sweep to estimate.
    Sweep(Handoff),
    /// The delays and the board's frame size (width, height) of the sweep just started:
    /// the depth worker that takes it builds its estimator and helper threads and sizes
    /// its buffers while the first sweep is acquired, instead of after that sweep's last
    /// frame (the plan took 7.7-9.1 ms at M = 16 here, which the first depth frame would
    /// otherwise wait for). With several workers the others still plan at their first
    /// sweep.
    Prepare(Vec<DelayPs>, (usize, usize)),
}

/// A raw sweep handed to the depth stage, with the sweep's name.
#[derive(Debug)]
pub struct Handoff {
    pub sweep: String,
    pub raw: RawSweep,
}

/// How the acquisition narrows and paces sweeps.
#[derive(Debug, Clone)]
pub struct Tuning {
    pub frame_rate_hz: f64,
    /// The camera's readout after an exposure, µs: a frame period is at least both.
    pub readout_us: u32,
    pub default_exposure_us: u32,
    pub min_period: Duration,
    /// How long to keep reopening a lost board before idling with a fault, and the wait
    /// between two attempts at recovering the delayer.
    pub reopen: Duration,
    /// Sample delays of interest (s): a delay outside is not swept (scene economy).
    pub window_s: Option<(f64, f64)>,
}

/// The acquisition thread's body.
pub struct AcqLoop<C: Camera> {
    pub acq: Acquisition<C>,
    /// Finds and opens the camera again after it was lost.
    pub connect: Box<dyn FnMut() -> Result<C, BoardError> + Send>,
    pub shared: Arc<Shared>,
    pub control: Receiver<Control>,
    pub to_stage: Sender<ToStage>,
    /// Raw sweeps handed back by the depth stage, for reuse.
    pub free: Receiver<RawSweep>,
    /// Raw sweeps for recorders (only filled while someone records).
    pub raw_out: tokio::sync::broadcast::Sender<Arc<Handoff>>,
    pub tuning: Tuning,
    /// Whether the board is open and configured (false after a board fault).
    pub board_ok: bool,
}

struct Running {
    sweep: Sweep,
    delays: Vec<DelayPs>,
    /// Sweeps (rolling: depth frames) published so far.
    done: u32,
    /// A rolling sweep's window (None for a block sweep).
    window: Option<Rolling>,
}

/// What the acquisition loop keeps from one turn to the next.
#[derive(Default)]
struct Turns {
    running: Option<Running>,
    exposure_override: Option<u32>,
    /// A raw sweep buffer to fill next (one the stage had no room for, or an interrupted one).
    spare: Option<RawSweep>,
    last_start: Option<Instant>,
}

/// Whether the loop goes on after a turn.
enum Flow {
    Go,
    Shutdown,
}

impl<C: Camera> AcqLoop<C> {
    /// The thread's body: turns of the loop until `Control::Shutdown`, then the bench left
    /// safe. A panic inside a turn (a driver's or a simulator's bug) is caught: it is a
    /// counted fault with its message, the state says `faulted`, the sweep is abandoned and
    /// the board reopened at the next `sweep start`; the thread goes on answering commands
    /// and showing life to the watchdog.
    pub fn run(mut self) {
        // Stop, start and shutdown set the shared flag before they queue their command, so
        // the sweep in progress ends within a frame; every frame shows the watchdog life.
        self.acq.interrupt = Some(self.shared.interrupt.clone());
        let shared = self.shared.clone();
        self.acq.progress = Some(Box::new(move || shared.beat()));
        let mut t = Turns::default();
        loop {
            let turn = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.turn(&mut t)));
            match turn {
                Ok(Flow::Go) => {}
                Ok(Flow::Shutdown) => break,
                Err(payload) => {
                    t.running = None;
                    t.spare = None;
                    self.board_ok = false;
                    self.shared
                        .thread_panicked(DaemonThread::Acquisition, &panic_message(&*payload));
                }
            }
        }
        self.safe_state();
    }

    /// One turn: a command if one waits, else the next sweep of the one running.
    fn turn(&mut self, t: &mut Turns) -> Flow {
        self.shared.beat();
        let cmd = if t.running.is_some() {
            self.control.try_recv().ok()
        } else {
            match self.control.recv_timeout(Duration::from_millis(200)) {
                Ok(c) => Some(c),
                Err(RecvTimeoutError::Timeout) => None,
                Err(RecvTimeoutError::Disconnected) => Some(Control::Shutdown),
            }
        };
        if let Some(cmd) = cmd {
            self.shared.interrupt.store(false, Ordering::Release);
            match cmd {
                Control::Shutdown => return Flow::Shutdown,
                Control::Stop => {
                    t.running = None;
                    let _ = self.acq.board.stop();
                    let mut l = self.shared.live();
                    if l.state != RunState::Fault {
                        l.state = RunState::Idle;
                    }
                    tracing::info!("acquisition stopped");
                }
                Control::SetExposure(us) => {
                    t.exposure_override = Some(us);
                    if let Some(r) = &t.running {
                        let sweep = r.sweep.clone();
                        t.running = self.begin(sweep, t.exposure_override);
                    }
                }
                Control::Start(sweep) => {
                    if !self.board_ok {
                        self.board_ok = self.reopen_board();
                    }
                    t.running = if self.board_ok {
                        self.begin(sweep, t.exposure_override)
                    } else {
                        None
                    };
                }
            }
            return Flow::Go;
        }
        let Some(r) = t.running.as_mut() else {
            return Flow::Go;
        };
        if !self.board_ok {
            self.board_ok = self.reopen_board();
            if self.board_ok {
                let sweep = r.sweep.clone();
                t.running = self.begin(sweep, t.exposure_override);
            }
            return Flow::Go;
        }
        if r.window.is_some() {
            return self.rolling_turn(t);
        }
        if let Some(last) = t.last_start {
            let wait = self.tuning.min_period.saturating_sub(last.elapsed());
            if !wait.is_zero() {
                self.pause(wait);
                return Flow::Go;
            }
        }
        t.last_start = Some(Instant::now());
        let mut buf = t
            .spare
            .take()
            .or_else(|| self.free.try_recv().ok())
            .unwrap_or_else(RawSweep::empty);
        self.acq.params.frames_per_delay = r.sweep.frames_per_delay;
        let t0 = Instant::now();
        match self.acq.sweep_into(&r.delays, &mut buf) {
            Ok(()) => {
                self.shared.counters.bench_us.fetch_add(
                    buf.bench
                        .last_end_us
                        .saturating_sub(buf.bench.first_start_us),
                    Ordering::Relaxed,
                );
                let used = buf.bench.used;
                self.publish(&mut t.spare, r, buf, used, t0);
                if r.sweep.repeat > 0 && r.done >= r.sweep.repeat {
                    self.finished(t);
                }
            }
            Err(AcqError::Interrupted) => t.spare = Some(buf),
            Err(e) => {
                t.spare = Some(buf);
                tracing::warn!(kind = e.kind(), "sweep failed: {e}");
                self.shared.fault(fault_kind(&e), e.to_string());
                match e {
                    AcqError::Board(_) | AcqError::FrameSize { .. } => self.board_ok = false,
                    _ => self.pause(Duration::from_millis(100)),
                }
            }
        }
        Flow::Go
    }

    /// One raw frame of a rolling sweep into its window and, once every delay holds its
    /// frames, the window to the depth stage as a sweep (no pacing: the camera's rate is
    /// the point).
    fn rolling_turn(&mut self, t: &mut Turns) -> Flow {
        let r = t.running.as_mut().expect("a running sweep");
        let window = r.window.as_mut().expect("a rolling sweep");
        let t0 = Instant::now();
        match self.acq.rolling_step(window) {
            Ok(()) => {
                // Every raw frame is counted as it is used, the window's first ones too.
                let c = &self.shared.counters;
                c.frames.fetch_add(1, Ordering::Relaxed);
                if !window.full() {
                    return Flow::Go;
                }
                let mut buf = t
                    .spare
                    .take()
                    .or_else(|| self.free.try_recv().ok())
                    .unwrap_or_else(RawSweep::empty);
                window.window_into(&mut buf);
                // The bench time the stream advanced by: this frame's exposure period
                // (each window overlaps the last but for one frame).
                c.bench_us.fetch_add(
                    (1e6 / self.tuning.frame_rate_hz.max(1e-3)) as u64,
                    Ordering::Relaxed,
                );
                self.publish(&mut t.spare, r, buf, 0, t0);
                if r.sweep.repeat > 0 && r.done >= r.sweep.repeat {
                    self.finished(t);
                }
            }
            Err(AcqError::Interrupted) => {}
            Err(e) => {
                tracing::warn!(kind = e.kind(), "rolling sweep failed: {e}");
                self.shared.fault(fault_kind(&e), e.to_string());
                match e {
                    AcqError::Board(_) | AcqError::FrameSize { .. } => self.board_ok = false,
                    _ => self.pause(Duration::from_millis(100)),
                }
            }
        }
        Flow::Go
    }

    /// A sweep (or a rolling window) done: counted (with `frames` raw frames not counted
    /// yet), shown to raw subscribers, handed to the depth stage (a full hand-off drops it,
    /// counted, and keeps its buffer in `spare`).
    fn publish(
        &mut self,
        spare: &mut Option<RawSweep>,
        r: &mut Running,
        buf: RawSweep,
        frames: u64,
        t0: Instant,
    ) {
        let c = &self.shared.counters;
        c.sweeps.fetch_add(1, Ordering::Relaxed);
        c.frames.fetch_add(frames, Ordering::Relaxed);
        c.discarded_settle
            .fetch_add(buf.bench.discarded_settle, Ordering::Relaxed);
        c.discarded_late
            .fetch_add(buf.bench.discarded_late, Ordering::Relaxed);
        c.board_drops
            .fetch_add(buf.frames_dropped, Ordering::Relaxed);
        {
            let mut l = self.shared.live();
            l.latencies.sweep.push(t0.elapsed().as_secs_f64() * 1e3);
            l.state = RunState::Running;
            if let Some(f) = l.last_fault.as_mut() {
                f.recovered = true;
            }
        }
        if self.shared.subscribers.raw.load(Ordering::Relaxed) > 0 {
            let shared = &self.shared;
            shared.raw_ring.send(&shared.counters.client_drops, || {
                let _ = self.raw_out.send(Arc::new(Handoff {
                    sweep: r.sweep.name.clone(),
                    raw: buf.clone(),
                }));
            });
        }
        let h = Handoff {
            sweep: r.sweep.name.clone(),
            raw: buf,
        };
        if let Err(e) = self.to_stage.try_send(ToStage::Sweep(h)) {
            c.stage_drops.fetch_add(1, Ordering::Relaxed);
            if let ToStage::Sweep(h) = e.into_inner() {
                *spare = Some(h.raw);
            }
        }
        r.done += 1;
    }

    /// The running sweep has run its `repeat`: the acquisition goes idle.
    fn finished(&mut self, t: &mut Turns) {
        if let Some(r) = t.running.take() {
            if let Some(left_out) = self.shared.log_limits.finished.allow(now_ms()) {
                tracing::info!(sweep = %clean(&r.sweep.name), runs = r.done, left_out, "sweep finished");
            }
        }
        self.shared.live().state = RunState::Idle;
    }

    /// Configure the board for `sweep` and start streaming; `None` if it cannot run.
    fn begin(&mut self, sweep: Sweep, exposure_override: Option<u32>) -> Option<Running> {
        let delays = sweep.delays_of_interest(self.tuning.window_s);
        // A client's `set_exposure` holds for every sweep; a target sweep's plan was made
        // at it (`super::target`).
        let exposure = exposure_override.unwrap_or(sweep.exposure_us);
        {
            let mut l = self.shared.live();
            l.sweep = Some(sweep.name.clone());
            l.delays_ps = delays.iter().map(|d| d.0).collect();
            l.exposure_us = exposure;
            // A new start (or exposure) is judged again by its first depth frame.
            l.judged_sweep = None;
            l.sweep_note = None;
        }
        // The server refuses such a sweep before it gets here; a sweep that still does is
        // a fault, never a silent start.
        if let Err(e) = sweep.check_window(self.tuning.window_s) {
            self.shared.fault(FaultKind::Sweep, e);
            return None;
        }
        if delays.is_empty() {
            self.shared.fault(
                FaultKind::Sweep,
                format!(
                    "sweep `{}` has no delays (a target sweep not planned)",
                    sweep.name
                ),
            );
            return None;
        }
        let fps = self
            .tuning
            .frame_rate_hz
            .min(1e6 / (exposure.max(1) + self.tuning.readout_us) as f64);
        // The first delay is set before the stream starts, so the first exposure has it
        // and the first sweep discards nothing for it. A delayer that fails here fails
        // the sweep's first delay the same way: the sweep loop reports it.
        if let Err(e) = self.acq.preset(delays[0]) {
            tracing::warn!("could not preset the first delay: {e}");
        }
        let mut started = Instant::now();
        let setup = self
            .acq
            .board
            .stop()
            .and_then(|_| self.acq.board.configure(exposure, fps))
            .and_then(|_| {
                started = Instant::now();
                self.acq.board.start()
            });
        if let Err(e) = setup {
            tracing::warn!("board setup failed: {e}");
            self.shared.fault(FaultKind::Board, e.to_string());
            self.board_ok = false;
            return None;
        }
        self.acq.stream_started(started);
        // The acknowledged delays the sweeps will carry are these (validated on the
        // delayer's grid), so the stage can plan for them now. A full hand-off means the
        // stage is busy: it then plans at the first sweep, as it would without this.
        let size = self.acq.board.size();
        let _ = self
            .to_stage
            .try_send(ToStage::Prepare(delays.clone(), size));
        self.shared.live().state = RunState::Running;
        self.shared.thread_recovered(DaemonThread::Acquisition);
        // Clients can start sweeps as fast as they like: the line is rate-limited.
        if let Some(left_out) = self.shared.log_limits.started.allow(now_ms()) {
            tracing::info!(
                sweep = %clean(&sweep.name),
                delays = delays.len(),
                exposure_us = exposure,
                left_out,
                "sweep started"
            );
        }
        let window = sweep
            .rolling
            .then(|| Rolling::new(&delays, sweep.frames_per_delay, size));
        Some(Running {
            sweep,
            delays,
            done: 0,
            window,
        })
    }

    /// Try to reopen the board for up to the configured time; false if it is still gone.
    fn reopen_board(&mut self) -> bool {
        let deadline = Instant::now() + self.tuning.reopen;
        let mut wait = Duration::from_millis(50);
        loop {
            self.shared.beat();
            match (self.connect)() {
                Ok(b) => {
                    tracing::info!("board reopened");
                    self.acq.board = b;
                    return true;
                }
                Err(e) => {
                    if Instant::now() >= deadline || self.stop_requested() {
                        self.shared
                            .fault(FaultKind::Board, format!("board lost: {e}"));
                        return false;
                    }
                }
            }
            self.pause(wait);
            wait = (wait * 2).min(Duration::from_secs(1));
        }
    }

    fn stop_requested(&self) -> bool {
        self.shared.interrupt.load(Ordering::Acquire) || !self.control.is_empty()
    }

    /// Sleep up to `d`, waking early for a command.
    fn pause(&self, d: Duration) {
        let end = Instant::now() + d;
        while Instant::now() < end && !self.stop_requested() {
            std::thread::sleep((end - Instant::now()).min(Duration::from_millis(20)));
        }
    }

    /// Leave the bench safe: the board stops streaming; the delayer keeps its
    /// acknowledged delay (a delay is not a hazard, and a restart re-sets it).
    fn safe_state(&mut self) {
        match self.acq.board.stop() {
            Ok(()) => tracing::info!("board stopped"),
            Err(e) => tracing::warn!("could not stop the board: {e}"),
        }
    }
}
