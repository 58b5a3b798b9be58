//! The daemon's wiring: every thread and channel, built in one place ([`serve`], which reads
//! as this table top to bottom), and what each may block on.
//!
//! | thread or task | takes from | gives to | may block on |
//! |---|---|---|---|
//! | `pptof-acq` ([`acquire::AcqLoop`]) | `control` (crossbeam, unbounded: start, stop, exposure, load), `free` (buffers back from the stage) | `stage` (crossbeam, bounded `[depth] queue`; `try_send`, a full queue is a counted drop), `raw` (broadcast ring of `[daemon] client_queue`) | the instruments (serial, USB, libroyale), `control` for 200 ms when idle, the `Shared` mutexes briefly |
//! | `pptof-depth-N` ([`depth::spawn`]) | `stage` | `free` (every raw buffer, used or not), `frames` (broadcast ring; a slow reader loses the oldest), `Shared::planning.wanted` (a `Notify`) | `stage` (waiting for work); briefly, the live state once per frame (which status requests and client writers also take), the running plan and last frame (shared only with `start` and re-planning), each ring's sender lock (shared only with a new subscription; a client's ring position is atomics, so its reads never hold the sender up) and tokio's broadcast tail |
//! | `server::serve` (the accept loop) | the listener | a [`Session`](super::session::Session) per client, a refusal ([`super::refuse`]) past `max_clients` | the listener |
//! | a client's session: its reader task and its writer | the socket, `frames`, `raw`, its own `replies` (mpsc, 16) and `subs` (watch) | `control`, the socket | the socket, with the idle timeout |
//! | `start::replan_when_asked` | `Shared::planning.wanted` | `control` | the notification |
//! | `feed_watchdog` | the acquisition's heartbeat in `Shared` | systemd (`WATCHDOG=1`) | its timer |
//! | the runtime's main future | `stop` (watch, from a [`Handle`]), SIGTERM, SIGINT, SIGHUP | `clients_stop` (watch, to every client task), `control` (stop), the sweeps reload | the signals |

use super::acquire::{AcqLoop, Control, Handoff, ToStage, Tuning};
use super::config::{Backend, Config};
use super::ctx::Ctx;
use super::notify::{Notifier, NotifyState};
use super::state::{self, Shared};
use super::{depth, lag, listen, prepare, server, start, sweeps, target};
use super::{DaemonError, Options, Ready};
use crate::acquisition::Acquisition;
use crate::acquisition::RawSweep;
use crate::device::pmd::camera::Camera;
use crate::device::pmd::driver::BoardError;
use crate::stage::DepthOutput;
use hw_sim::bench::SimBench;
use pptof_protocol::status::RunState;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{broadcast, watch};

/// Instruments opened (by `super::bench`, for the configured backend), before the
/// threads start.
pub(super) struct Bench<C: Camera> {
    pub(super) acq: Acquisition<C>,
    pub(super) connect: Box<dyn FnMut() -> Result<C, BoardError> + Send>,
    pub(super) threshold_note: String,
    /// The camera's calibrated lens, where it reports one (Royale).
    pub(super) lens: Option<pptof_base::lens::Lens>,
}

/// Build the daemon on an opened bench and run it until `stop` (or a signal): the shared
/// state, the runtime and the socket, the channels, the acquisition thread, the depth
/// workers, the client tasks; then stop them in the reverse order.
pub(super) fn serve<C: Camera + 'static>(
    opts: Options,
    mut bench: Bench<C>,
    world: Option<Arc<hw_sim::world::World>>,
    sim: Option<Arc<Mutex<SimBench>>>,
    mut stop: watch::Receiver<bool>,
    ready: std::sync::mpsc::Sender<Ready>,
) -> Result<(), DaemonError> {
    let cfg = &opts.config;
    let mut prepared = prepare::prepare(
        cfg,
        world.as_deref(),
        bench.lens.as_ref(),
        bench.acq.psd.max_ps(),
    )?;
    let (window, first) = (prepared.window, prepared.first.take());
    let shared = shared_state(cfg, &bench, prepared);
    let socket = opts
        .socket
        .clone()
        .unwrap_or_else(|| cfg.daemon.socket.clone());
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("pptofd-io")
        .enable_all()
        .build()?;
    // SIGTERM, SIGINT and SIGHUP are taken before the socket appears: a client (or
    // systemd) may signal as soon as it can connect, and a signal without its handler
    // would kill the daemon with its socket left behind.
    let (listener, signals) = {
        let _g = rt.enter();
        let signals = opts.signals.then(Signals::take).flatten();
        (listen::bind(&socket, cfg)?, signals)
    };
    let ch = Channels::new(cfg);
    // The exposures the camera takes (what it says; the sweeps' own range otherwise).
    let exposure_limits_us = bench.acq.board.exposure_limits_us().unwrap_or((1, 50_000));
    let acq_thread = spawn_acquisition(AcqLoop {
        acq: bench.acq,
        connect: bench.connect,
        shared: shared.clone(),
        control: ch.control_rx,
        to_stage: ch.stage_tx,
        free: ch.free_rx,
        raw_out: ch.raw_tx.clone(),
        tuning: Tuning {
            frame_rate_hz: cfg.camera.frame_rate_hz,
            readout_us: cfg.camera.readout_us,
            default_exposure_us: cfg.camera.exposure_us,
            min_period: Duration::from_millis(cfg.sweeps.min_period_ms),
            reopen: Duration::from_secs_f64(cfg.camera.reopen_s),
            window_s: window,
        },
        board_ok: true,
    })?;
    let workers = depth::spawn(
        cfg.depth.workers,
        cfg.depth.realtime_priority,
        ch.stage_rx,
        ch.free_tx,
        shared.clone(),
        ch.frames_tx.clone(),
    )?;
    shared.live().state = RunState::Idle;
    if let Some(s) = first {
        let _ = ch.control_tx.send(Control::Start(s));
    }
    let ctx = Arc::new(Ctx {
        shared: shared.clone(),
        control: ch.control_tx.clone(),
        frames: ch.frames_tx,
        raw: ch.raw_tx,
        max_clients: cfg.daemon.max_clients,
        budget: prepare::budget(cfg),
        idle: Duration::from_secs_f64(cfg.daemon.idle_timeout_s),
        frame_rate_hz: cfg.camera.frame_rate_hz,
        plan_camera: target::PlanCamera {
            timing: crate::depth::planner::exposure::CameraTiming {
                frame_rate_hz: cfg.camera.frame_rate_hz,
                readout_us: cfg.camera.readout_us,
                exposure_limits_us,
            },
            tap_full_scale_dn: cfg.sensor.tap_full_scale() as f64,
        },
        window_s: window,
        refusing: std::sync::atomic::AtomicUsize::new(0),
    });
    let tasks = Tasks {
        notifier: opts.notifier.clone(),
        frame_timeout: Duration::from_millis(cfg.camera.frame_timeout_ms),
        sweeps_file: cfg.sweeps.file.clone(),
        socket: socket.clone(),
        control: ch.control_tx,
        acq_thread,
        sim,
        ready,
    };
    rt.block_on(tasks.run(ctx, listener, &mut stop, signals));
    rt.shutdown_timeout(Duration::from_millis(200));
    drop(workers);
    let _ = std::fs::remove_file(&socket);
    tracing::info!("pptofd stopped");
    Ok(())
}

/// The state every thread and task shares, with the prepared setup, stage and sweeps in it.
fn shared_state<C: Camera>(
    cfg: &Config,
    bench: &Bench<C>,
    prepared: prepare::Prepared,
) -> Arc<Shared> {
    let mut shared = Shared::new(
        match cfg.camera.backend {
            Backend::Sim => "sim",
            Backend::Usb => "usb",
            Backend::V4l2 => "v4l2",
            Backend::Royale => "royale",
        },
        bench.threshold_note.clone(),
        bench.acq.psd.max_ps(),
        cfg.camera.exposure_us,
    );
    shared.camera_info = prepared.setup.camera_info.clone();
    shared.calibration.reference = cfg.calibration.reference.clone();
    shared.calibration.fixed_offset_m = cfg.calibration.depth_offset_m;
    shared.calibration.noise_file = cfg.sensor.file.clone();
    shared.calibration.replace(prepared.setup, prepared.stage);
    shared.frame_ring = lag::Ring::new(cfg.daemon.client_queue);
    shared.raw_ring = lag::Ring::new(cfg.daemon.client_queue);
    *shared.library.get_mut().expect("fresh") = prepared.library;
    Arc::new(shared)
}

/// The channels of the table above, both ends of each.
struct Channels {
    control_tx: crossbeam_channel::Sender<Control>,
    control_rx: crossbeam_channel::Receiver<Control>,
    stage_tx: crossbeam_channel::Sender<ToStage>,
    stage_rx: crossbeam_channel::Receiver<ToStage>,
    free_tx: crossbeam_channel::Sender<RawSweep>,
    free_rx: crossbeam_channel::Receiver<RawSweep>,
    frames_tx: broadcast::Sender<Arc<DepthOutput>>,
    raw_tx: broadcast::Sender<Arc<Handoff>>,
}

impl Channels {
    fn new(cfg: &Config) -> Channels {
        let (control_tx, control_rx) = crossbeam_channel::unbounded();
        let (stage_tx, stage_rx) = crossbeam_channel::bounded(cfg.depth.queue);
        let (free_tx, free_rx) = crossbeam_channel::unbounded();
        let (frames_tx, _) = broadcast::channel(cfg.daemon.client_queue);
        let (raw_tx, _) = broadcast::channel(cfg.daemon.client_queue);
        Channels {
            control_tx,
            control_rx,
            stage_tx,
            stage_rx,
            free_tx,
            free_rx,
            frames_tx,
            raw_tx,
        }
    }
}

/// Start `pptof-acq`. A panic inside a turn is caught by the loop; one that escapes it
/// (while leaving the bench safe) ends the thread, which nothing restarts.
fn spawn_acquisition<C: Camera + 'static>(
    acq: AcqLoop<C>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    let shared = acq.shared.clone();
    std::thread::Builder::new()
        .name("pptof-acq".into())
        .spawn(move || {
            let end = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| acq.run()));
            if let Err(payload) = end {
                shared.thread_ended(
                    state::DaemonThread::Acquisition,
                    &state::panic_message(&*payload),
                );
            }
        })
}

/// What the runtime's tasks need besides the clients' context.
struct Tasks {
    notifier: Notifier,
    frame_timeout: Duration,
    sweeps_file: Option<PathBuf>,
    socket: PathBuf,
    control: crossbeam_channel::Sender<Control>,
    acq_thread: std::thread::JoinHandle<()>,
    /// The simulated bench, handed to a test's [`Handle`](super::Handle) once ready.
    sim: Option<Arc<Mutex<SimBench>>>,
    ready: std::sync::mpsc::Sender<Ready>,
}

impl Tasks {
    /// The runtime's part: the re-planner, the accept loop, the watchdog; readiness; then
    /// the wait for a stop, and the stop itself (clients told, the acquisition ended).
    async fn run(
        self,
        ctx: Arc<Ctx>,
        listener: tokio::net::UnixListener,
        stop: &mut watch::Receiver<bool>,
        signals: Option<Signals>,
    ) {
        let shared = ctx.shared.clone();
        let budget = ctx.budget;
        let (clients_stop, clients_stop_rx) = watch::channel(false);
        tokio::spawn(start::replan_when_asked(ctx.clone()));
        tokio::spawn(server::serve(listener, ctx, clients_stop_rx));
        if let Some(period) = self.notifier.watchdog_period() {
            tokio::spawn(feed_watchdog(
                self.notifier.clone(),
                shared.clone(),
                period,
                self.frame_timeout,
            ));
        }
        tracing::info!(socket = %self.socket.display(), "pptofd ready");
        let status = format!("serving on {}", self.socket.display());
        let _ = self
            .notifier
            .notify(&[NotifyState::Ready, NotifyState::Status(&status)]);
        let _ = self.ready.send(Ready {
            socket: self.socket.clone(),
            shared: shared.clone(),
            sim: self.sim,
        });
        let reload = || reload_sweeps(self.sweeps_file.as_deref(), &shared, &budget);
        let why = wait_for_stop(stop, signals, reload).await;
        tracing::info!("stopping ({why})");
        let _ = self
            .notifier
            .notify(&[NotifyState::Stopping, NotifyState::Status("stopping")]);
        shared.live().state = RunState::Stopping;
        let _ = clients_stop.send(true);
        stop_acquisition(&shared, &self.control, self.acq_thread).await;
        // Let the clients' tasks send their last event.
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Send `WATCHDOG=1` every `period` while the acquisition shows progress: it beats at
/// every frame and every state change of a sweep, so a long sweep keeps the watchdog fed
/// and a stuck acquisition (no sign of life for [`stuck_after`]) lets systemd restart us.
async fn feed_watchdog(
    notifier: Notifier,
    shared: Arc<Shared>,
    period: Duration,
    frame_timeout: Duration,
) {
    let alive_ms = stuck_after(frame_timeout).as_millis() as u64;
    let mut t = tokio::time::interval(period);
    t.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        t.tick().await;
        if watchdog_due(&shared, alive_ms) {
            let _ = notifier.notify(&[NotifyState::Watchdog]);
        }
    }
}

/// Whether the watchdog is fed now: the acquisition showed life within `alive_ms` and no
/// thread of the daemon has ended (a caught panic is recovered from; a lost thread is not).
fn watchdog_due(shared: &Shared, alive_ms: u64) -> bool {
    shared.heartbeat_age_ms() < alive_ms
        && !shared
            .thread_ended
            .load(std::sync::atomic::Ordering::Acquire)
}

/// Interrupt the sweep in progress, end the acquisition thread and give it up to 1.5 s
/// to leave the bench safe (the board stopped); a thread that does not end is left.
async fn stop_acquisition(
    shared: &Shared,
    control: &crossbeam_channel::Sender<Control>,
    acq_thread: std::thread::JoinHandle<()>,
) {
    shared
        .interrupt
        .store(true, std::sync::atomic::Ordering::Release);
    let _ = control.send(Control::Shutdown);
    let joined = tokio::task::spawn_blocking(move || acq_thread.join());
    if tokio::time::timeout(Duration::from_millis(1500), joined)
        .await
        .is_err()
    {
        tracing::warn!("the acquisition did not stop within 1.5 s; leaving it");
    }
}

/// How long the acquisition may show no progress before it counts as stuck and the
/// watchdog goes unfed: a live one beats at least once per frame timeout (a frame, or the
/// timeout's fault), idle or between sweeps every 200 ms; one second of slack.
pub fn stuck_after(frame_timeout: Duration) -> Duration {
    frame_timeout + Duration::from_secs(1)
}

/// The daemon's signals, taken from the default actions.
struct Signals {
    term: tokio::signal::unix::Signal,
    int: tokio::signal::unix::Signal,
    hup: tokio::signal::unix::Signal,
}

impl Signals {
    /// SIGTERM, SIGINT and SIGHUP, or `None` if they cannot be taken (inside a runtime).
    fn take() -> Option<Signals> {
        use tokio::signal::unix::{signal, SignalKind};
        Some(Signals {
            term: signal(SignalKind::terminate()).ok()?,
            int: signal(SignalKind::interrupt()).ok()?,
            hup: signal(SignalKind::hangup()).ok()?,
        })
    }
}

/// Wait for the external stop, or SIGTERM / SIGINT; returns what it was. SIGHUP calls
/// `reload` and goes on waiting.
async fn wait_for_stop(
    stop: &mut tokio::sync::watch::Receiver<bool>,
    signals: Option<Signals>,
    reload: impl Fn(),
) -> &'static str {
    let Some(Signals {
        mut term,
        mut int,
        mut hup,
    }) = signals
    else {
        let _ = stop.wait_for(|&s| s).await;
        return "asked to stop";
    };
    loop {
        tokio::select! {
            _ = term.recv() => return "SIGTERM",
            _ = int.recv() => return "SIGINT",
            _ = hup.recv() => reload(),
            _ = stop.wait_for(|&s| s) => return "asked to stop",
        }
    }
}

/// SIGHUP: read the sweeps file again into the library (a sweep that runs goes on as it
/// was loaded; a file that no longer parses leaves the library as it was). Everything
/// else in the config is read at start only, and the log says so.
fn reload_sweeps(file: Option<&std::path::Path>, shared: &Shared, budget: &sweeps::Budget) {
    let Some(file) = file else {
        tracing::info!("SIGHUP: no [sweeps] file to reload; the rest of the config is read at start only (restart to change it)");
        return;
    };
    match sweeps::load_within(file, shared.max_ps, budget) {
        Ok(loaded) => {
            let n = loaded.len();
            let mut lib = shared.library.lock().unwrap_or_else(|p| p.into_inner());
            for s in loaded {
                lib.insert(s.name.clone(), s);
            }
            tracing::info!(
                "SIGHUP: reloaded {n} sweeps from {}; the rest of the config is read at start only (restart to change it)",
                file.display()
            );
        }
        Err(e) => {
            tracing::warn!("SIGHUP: the sweeps file was not reloaded, the loaded sweeps stay: {e}")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The watchdog is fed while the acquisition beats, through a caught panic (a fault the
    /// daemon recovers from), and never once a thread has ended.
    #[test]
    fn the_watchdog_goes_unfed_only_when_a_thread_has_ended() {
        let shared = Shared::new("sim", String::new(), 50_000, 5000);
        shared.beat();
        assert!(watchdog_due(&shared, 1000));
        shared.thread_panicked(state::DaemonThread::Depth, "boom");
        assert_eq!(shared.status().state, RunState::Faulted);
        assert!(
            watchdog_due(&shared, 1000),
            "a caught panic is recovered from"
        );
        shared.thread_recovered(state::DaemonThread::Depth);
        assert_ne!(shared.status().state, RunState::Faulted);
        shared.thread_ended(state::DaemonThread::Acquisition, "boom");
        shared.beat();
        assert!(!watchdog_due(&shared, 1000));
        shared.thread_recovered(state::DaemonThread::Acquisition);
        let s = shared.status();
        assert_eq!(s.state, RunState::Faulted, "an ended thread stays faulted");
        assert!(s
            .last_fault
            .unwrap()
            .message
            .contains("the acquisition thread ended (boom)"));
    }
}
