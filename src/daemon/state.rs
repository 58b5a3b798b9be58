//! What the daemon's stages share: counters (atomics, written by one stage each), the
//! sweep library, the state, the last fault and latency histories, and the status report
//! built from them (the `status` command's result, docs/socket-protocol.md).

use super::sweeps::Sweep;
use pptof_protocol::status::{
    CalibrationStatus, CounterSnapshot, Fault, FaultKind, LatencySummary, RunState, Status,
    StatusLatency,
};
use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Monotonic counters since the daemon started.
#[derive(Debug, Default)]
pub struct Counters {
    /// Sweeps the acquisition completed.
    pub sweeps: AtomicU64,
    /// Raw frames averaged into completed sweeps.
    pub frames: AtomicU64,
    /// Raw frames lost in the board's stream (sequence gaps: corrupted, stalled, late).
    pub board_drops: AtomicU64,
    /// Raw frames read and discarded after a delay change: by a fixed settle count, and
    /// because their exposure began before the acknowledgement.
    pub discarded_settle: AtomicU64,
    pub discarded_late: AtomicU64,
    /// Bench time of the completed sweeps, µs on the board's clock.
    pub bench_us: AtomicU64,
    /// Sweeps dropped because the depth stage was behind.
    pub stage_drops: AtomicU64,
    /// Sweeps the depth stage refused (e.g. a delay set the estimator cannot use).
    pub stage_errors: AtomicU64,
    /// Depth frames produced.
    pub depth_frames: AtomicU64,
    /// Sweeps not estimated because no client subscribed to a depth output.
    pub not_estimated: AtomicU64,
    /// Sweeps not estimated because the daemon has no reference curve yet.
    pub uncalibrated: AtomicU64,
    /// Target sweeps planned again because their frames fell short.
    pub replans: AtomicU64,
    /// Depth frames (or raw sweeps) lost by slow clients, summed over clients.
    pub client_drops: AtomicU64,
    /// Faults of the bench (instrument errors), each recovered from or still present.
    pub faults: AtomicU64,
    /// Messages from clients refused as malformed.
    pub bad_messages: AtomicU64,
    /// Clients connected now, and since the start.
    pub clients: AtomicUsize,
    pub clients_total: AtomicU64,
}

impl Counters {
    pub fn snapshot(&self) -> CounterSnapshot {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        CounterSnapshot {
            sweeps: g(&self.sweeps),
            frames: g(&self.frames),
            board_drops: g(&self.board_drops),
            raw_frames_discarded_settle: g(&self.discarded_settle),
            raw_frames_discarded_late: g(&self.discarded_late),
            bench_seconds: g(&self.bench_us) as f64 * 1e-6,
            stage_drops: g(&self.stage_drops),
            stage_errors: g(&self.stage_errors),
            depth_frames: g(&self.depth_frames),
            sweeps_not_estimated: g(&self.not_estimated),
            sweeps_uncalibrated: g(&self.uncalibrated),
            replans: g(&self.replans),
            client_drops: g(&self.client_drops),
            faults: g(&self.faults),
            bad_messages: g(&self.bad_messages),
            clients: self.clients.load(Ordering::Relaxed),
            clients_total: g(&self.clients_total),
        }
    }
}

/// The fault kind of an acquisition error, as the status reports it.
pub fn fault_kind(e: &crate::acquisition::AcqError) -> FaultKind {
    use crate::acquisition::AcqError;
    match e {
        AcqError::Delayer(_) => FaultKind::Delayer,
        AcqError::Board(_) => FaultKind::Board,
        AcqError::FrameSize { .. } => FaultKind::FrameSize,
        AcqError::Interrupted => FaultKind::Interrupted,
    }
}

/// The last `N` values of one latency, ms.
#[derive(Debug, Default)]
pub struct History(VecDeque<f64>);

const HISTORY: usize = 64;

impl History {
    pub fn push(&mut self, v: f64) {
        if self.0.len() == HISTORY {
            self.0.pop_front();
        }
        self.0.push_back(v);
    }

    pub fn summary(&self) -> LatencySummary {
        let mut v: Vec<f64> = self.0.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        LatencySummary {
            count: v.len(),
            last_ms: self.0.back().copied(),
            median_ms: (!v.is_empty()).then(|| v[v.len() / 2]),
            max_ms: v.last().copied(),
        }
    }
}

/// Recent latencies of each stage.
#[derive(Debug, Default)]
pub struct Latencies {
    /// One whole sweep's acquisition.
    pub sweep: History,
    /// The estimator on one sweep.
    pub estimate: History,
    /// From a sweep's last raw frame to its depth frame written to a client.
    pub delivery: History,
}

/// The mutable part of the state (behind one short-held lock).
#[derive(Debug)]
pub struct Live {
    pub state: RunState,
    /// The sweep running or last run.
    pub sweep: Option<String>,
    /// Its delays after the depth range of interest, ps.
    pub delays_ps: Vec<u32>,
    pub exposure_us: u32,
    /// The exposure a client set (`set_exposure`), µs: every sweep runs at it from then
    /// on, and a target sweep's plan keeps it.
    pub exposure_set_us: Option<u32>,
    pub last_fault: Option<Fault>,
    pub latencies: Latencies,
    /// How the depth threads are scheduled: "SCHED_FIFO priority 10", or "ordinary" and
    /// why (`super::realtime`).
    pub depth_scheduling: String,
    /// The plan of the running `scheme = "target"` sweep: what it was planned for and what
    /// it predicts (JSON, as `sweep start` replied).
    pub plan: Option<serde_json::Value>,
    /// The thread whose panic the state shows as `faulted`, until it works again (the
    /// acquisition: a sweep started; the depth stage: a frame made).
    pub thread_fault: Option<DaemonThread>,
    /// The sweep whose first depth frame was judged last (`super::judge`), and what it
    /// said of the sweep when it left almost no pixel valid.
    pub judged_sweep: Option<String>,
    pub sweep_note: Option<String>,
}

/// The daemon's supervised threads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DaemonThread {
    Acquisition,
    Depth,
}

impl DaemonThread {
    pub fn name(self) -> &'static str {
        match self {
            DaemonThread::Acquisition => "acquisition",
            DaemonThread::Depth => "depth",
        }
    }
}

/// A panic's message (what `panic!` was given), for a fault report.
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}

/// A target sweep running on its plan.
#[derive(Debug, Clone)]
pub struct RunningPlan {
    pub sweep: String,
    pub target: super::sweeps::Target,
    pub plan: Arc<serde_json::Value>,
    /// The planned delays, ps, and raw frames of one sweep: the frames of this plan.
    pub delays_ps: Vec<u32>,
    pub raw_frames: u64,
}

/// How many clients subscribe to what (each count kept by the client sessions).
#[derive(Debug, Default)]
pub struct Subscribers {
    /// Clients subscribed to the z-depth (the geometry runs only for them).
    pub depth: AtomicUsize,
    /// Clients subscribed to raw sweeps.
    pub raw: AtomicUsize,
    /// Clients subscribed to any depth output (depth, path, amplitude, validity, crlb): the
    /// stage estimates only for them.
    pub frames: AtomicUsize,
}

/// A `scheme = "target"` sweep's plan as the depth stage marks frames with it, and the
/// planning again when its frames fall short.
#[derive(Debug, Default)]
pub struct Planning {
    /// The running target sweep's plan (its frames carry it).
    pub target: Mutex<Option<RunningPlan>>,
    /// Frames of the running plan in a row that achieved worse than it allows.
    pub streak: AtomicU64,
    /// Notified by the depth stage when the running plan should be planned again (a
    /// permit waits if the planner task is busy).
    pub wanted: tokio::sync::Notify,
    /// The last depth frame made (what a `scheme = "target"` sweep is planned from).
    pub last_frame: Mutex<Option<Arc<crate::stage::DepthOutput>>>,
}

/// Shared by the acquisition, the depth stage and the socket server.
#[derive(Debug)]
pub struct Shared {
    /// This daemon's rate limits on the log lines clients can make it repeat.
    pub log_limits: super::logging::LogLimits,
    pub started: Instant,
    pub backend: String,
    /// The threshold generator's settings, as the operator reads them.
    pub threshold: String,
    /// The delayer's maximum delay, ps.
    pub max_ps: u32,
    pub counters: Counters,
    pub live: Mutex<Live>,
    /// Validated sweeps by name.
    pub library: Mutex<BTreeMap<String, Sweep>>,
    /// A target sweep's plan, what it is planned from, and the call to plan it again.
    pub planning: Planning,
    /// Set to abandon the current sweep at its next state change.
    pub interrupt: Arc<AtomicBool>,
    /// How many clients want what: the stages compute only what someone reads.
    pub subscribers: Subscribers,
    /// When the acquisition thread last showed life (ms since `started`), for the watchdog.
    pub heartbeat_ms: AtomicU64,
    /// Set when a thread of the daemon ended before the daemon did: nothing restarts it,
    /// so the watchdog goes unfed and systemd restarts the service.
    pub thread_ended: AtomicBool,
    /// The camera's intrinsics, when a scene file gives the bench geometry.
    pub camera_info: Option<pptof_protocol::camera_info::CameraInfo>,
    /// The rings of depth frames and raw sweeps to clients, with their subscribers'
    /// positions (losses counted when they happen).
    pub frame_ring: super::lag::Ring,
    pub raw_ring: super::lag::Ring,
    /// The depth stage and its setup, swapped when a calibration arrives.
    pub calibration: super::calibration::Slot,
}

impl Shared {
    pub fn new(backend: &str, threshold: String, max_ps: u32, exposure_us: u32) -> Shared {
        Shared {
            log_limits: super::logging::LogLimits::default(),
            started: Instant::now(),
            backend: backend.into(),
            threshold,
            max_ps,
            counters: Counters::default(),
            live: Mutex::new(Live {
                state: RunState::Starting,
                sweep: None,
                delays_ps: Vec::new(),
                exposure_us,
                exposure_set_us: None,
                last_fault: None,
                latencies: Latencies::default(),
                depth_scheduling: "ordinary".into(),
                plan: None,
                thread_fault: None,
                judged_sweep: None,
                sweep_note: None,
            }),
            library: Mutex::new(BTreeMap::new()),
            planning: Planning::default(),
            interrupt: Arc::new(AtomicBool::new(false)),
            camera_info: None,
            frame_ring: super::lag::Ring::new(1),
            raw_ring: super::lag::Ring::new(1),
            subscribers: Subscribers::default(),
            heartbeat_ms: AtomicU64::new(0),
            thread_ended: AtomicBool::new(false),
            calibration: Default::default(),
        }
    }

    /// What the status says of the calibration now.
    pub fn calibration_status(&self) -> CalibrationStatus {
        super::calibration::status(&self.calibration)
    }

    pub fn live(&self) -> std::sync::MutexGuard<'_, Live> {
        self.live.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn uptime_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }

    pub fn beat(&self) {
        self.heartbeat_ms
            .store(self.started.elapsed().as_millis() as u64, Ordering::Relaxed);
    }

    /// Milliseconds since the acquisition's last heartbeat.
    pub fn heartbeat_age_ms(&self) -> u64 {
        (self.started.elapsed().as_millis() as u64)
            .saturating_sub(self.heartbeat_ms.load(Ordering::Relaxed))
    }

    /// Record a fault of the bench.
    pub fn fault(&self, kind: FaultKind, message: String) {
        self.counters.faults.fetch_add(1, Ordering::Relaxed);
        let at_s = self.uptime_s();
        let mut l = self.live();
        l.state = RunState::Fault;
        l.last_fault = Some(Fault {
            kind,
            message,
            at_s,
            recovered: false,
        });
    }

    /// A panic of `thread`, caught: a counted fault with its message, and the state
    /// `faulted` until the thread works again ([`Shared::thread_recovered`]).
    pub fn thread_panicked(&self, thread: DaemonThread, message: &str) {
        tracing::error!("the {} thread panicked: {message}", thread.name());
        self.fault(
            FaultKind::Panic,
            format!("the {} thread panicked: {message}", thread.name()),
        );
        self.live().thread_fault = Some(thread);
    }

    /// `thread` ended before the daemon did (`why`: its panic, or how it ended): nothing
    /// restarts it, the state stays `faulted` and the watchdog goes unfed.
    pub fn thread_ended(&self, thread: DaemonThread, why: &str) {
        tracing::error!(
            "the {} thread ended: {why}; the daemon cannot recover without a restart",
            thread.name()
        );
        self.fault(
            FaultKind::Thread,
            format!(
                "the {} thread ended ({why}); restart pptofd (systemd does once the watchdog \
                 goes unfed)",
                thread.name()
            ),
        );
        self.live().thread_fault = Some(thread);
        self.thread_ended.store(true, Ordering::Release);
    }

    /// `thread` works again after a panic: the state no longer says `faulted` for it.
    pub fn thread_recovered(&self, thread: DaemonThread) {
        self.recovered_in(&mut self.live(), thread);
    }

    /// [`Shared::thread_recovered`] with the live state already held.
    pub fn recovered_in(&self, l: &mut Live, thread: DaemonThread) {
        if self.thread_ended.load(Ordering::Acquire) {
            return;
        }
        if l.thread_fault == Some(thread) {
            l.thread_fault = None;
            if let Some(f) = l.last_fault.as_mut() {
                f.recovered = true;
            }
        }
    }

    /// Whether anyone wants the z-depth (the geometry runs only then).
    pub fn wants_depth(&self) -> bool {
        self.subscribers.depth.load(Ordering::Relaxed) > 0
    }

    /// The `status` command's result.
    pub fn status(&self) -> Status {
        let sweeps = self
            .library
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .keys()
            .cloned()
            .collect();
        let l = self.live();
        Status {
            version: env!("CARGO_PKG_VERSION").into(),
            protocol: pptof_protocol::wire::VERSION,
            backend: self.backend.clone(),
            state: if l.thread_fault.is_some() {
                RunState::Faulted
            } else {
                l.state
            },
            sweep: l.sweep.clone(),
            sweeps,
            delays_ps: l.delays_ps.clone(),
            exposure_us: l.exposure_us,
            threshold: self.threshold.clone(),
            uptime_s: self.uptime_s(),
            counters: self.counters.snapshot(),
            latency: StatusLatency {
                sweep: l.latencies.sweep.summary(),
                estimate: l.latencies.estimate.summary(),
                delivery: l.latencies.delivery.summary(),
            },
            last_fault: l.last_fault.clone(),
            depth_scheduling: l.depth_scheduling.clone(),
            plan: l.plan.clone(),
            camera_info: self.camera_info.clone(),
            calibration: self.calibration_status(),
            sweep_note: l.sweep_note.clone(),
        }
    }
}
