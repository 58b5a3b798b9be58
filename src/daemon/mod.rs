//! `pptofd`: the service. It opens the bench (simulated in-process, or the real board and
//! serial instruments), loads the sweeps, starts the acquisition thread and the depth
//! workers, serves the Unix socket, tells systemd it is ready, and on SIGTERM or SIGINT
//! abandons the current delay, leaves the bench safe, removes its socket and exits.
//!
//! Threads: `pptof-acq` (blocking instrument I/O), `pptof-depth-N` (compute), and a
//! small tokio runtime for the socket, signals and the watchdog (DESIGN.md).

pub mod acquire;
pub mod config;
pub mod depth;
pub mod logging;
pub mod notify;
pub mod server;
pub mod state;

use crate::acquisition::{Acquisition, AcquisitionParams};
use crate::device::pmd::camera::Camera;
use crate::device::pmd::driver::{open_with_backoff, BoardError, PmdBoard};
use crate::device::prologix::Prologix;
use crate::device::psd::Psd;
use crate::device::pulsegen::{PulseSettings, Slope, ThresholdGenerator};
use crate::stage::{Setup, Stage, StageEstimator};
use acquire::{AcqLoop, Control, Handoff, Tuning};
use config::{Backend, Config, EstimatorName, OffsetMode, ThresholdMode};
use hw_sim::bench::SimBench;
use notify::Notifier;
use state::{RunState, Shared};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Why the daemon could not start (or ended badly).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DaemonError {
    #[error("{0}")]
    Config(#[from] config::ConfigError),
    #[error("{0}")]
    Sweeps(#[from] crate::sweeps::SweepError),
    #[error("scene: {0}")]
    Scene(String),
    #[error("the simulated bench: {0}")]
    Sim(String),
    #[error("the delayer: {0}")]
    Delayer(String),
    #[error("the threshold generator: {0}")]
    Threshold(String),
    #[error("the PMD board: {0}")]
    Board(String),
    #[error("depth stage: {0}")]
    Stage(#[from] crate::stage::StageError),
    #[error("socket {path}: {message}")]
    Socket { path: PathBuf, message: String },
    #[error("{0}")]
    Unsupported(String),
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

/// How to run the daemon.
pub struct Options {
    pub config: Config,
    /// Overrides `[daemon] socket`.
    pub socket: Option<PathBuf>,
    pub notifier: Notifier,
    /// Whether SIGTERM and SIGINT stop the daemon (the binary: yes; tests in-process: no).
    pub signals: bool,
}

/// A running daemon in this process (tests and tools; the binary uses [`run`]).
pub struct Handle {
    pub socket: PathBuf,
    pub shared: Arc<Shared>,
    /// The simulated bench, for fault injection (sim backend only).
    pub sim: Option<Arc<Mutex<SimBench>>>,
    stop: tokio::sync::watch::Sender<bool>,
    thread: Option<std::thread::JoinHandle<Result<(), DaemonError>>>,
}

impl Handle {
    /// Start a daemon on its own thread; returns once it is ready (socket bound, bench up).
    pub fn spawn(opts: Options) -> Result<Handle, DaemonError> {
        let (stop, stop_rx) = tokio::sync::watch::channel(false);
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("pptofd".into())
            .spawn(move || run_until(opts, stop_rx, ready_tx))?;
        match ready_rx.recv() {
            Ok(r) => Ok(Handle {
                socket: r.socket,
                shared: r.shared,
                sim: r.sim,
                stop,
                thread: Some(thread),
            }),
            Err(_) => Err(thread
                .join()
                .unwrap_or_else(|_| Err(DaemonError::Unsupported("the daemon panicked".into())))
                .err()
                .unwrap_or_else(|| DaemonError::Unsupported("the daemon ended".into()))),
        }
    }

    /// Stop as on SIGTERM and wait for the end.
    pub fn shutdown(mut self) -> Result<(), DaemonError> {
        let _ = self.stop.send(true);
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(DaemonError::Unsupported("the daemon panicked".into())),
            None => Ok(()),
        }
    }
}

impl Drop for Handle {
    fn drop(&mut self) {
        let _ = self.stop.send(true);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// What [`run_until`] reports once ready.
pub struct Ready {
    pub socket: PathBuf,
    pub shared: Arc<Shared>,
    pub sim: Option<Arc<Mutex<SimBench>>>,
}

/// Run the daemon until a signal (if enabled in `opts`); the binary's main loop.
pub fn run(opts: Options) -> Result<(), DaemonError> {
    let (_stop, stop_rx) = tokio::sync::watch::channel(false);
    let (ready_tx, _ready_rx) = std::sync::mpsc::channel();
    run_until(opts, stop_rx, ready_tx)
}

/// The threshold generator's settings from the config.
fn pulse_settings(cfg: &Config) -> PulseSettings {
    let t = &cfg.threshold;
    PulseSettings {
        high_v: t.high_v,
        low_v: t.low_v,
        width_s: t.width_ns * 1e-9,
        slope: if t.slope == "negative" {
            Slope::Negative
        } else {
            Slope::Positive
        },
    }
}

/// Instruments opened, before the threads start.
struct Bench<C: Camera> {
    acq: Acquisition<C>,
    connect: Box<dyn FnMut() -> Result<C, BoardError> + Send>,
    threshold_note: String,
}

/// Open the delayer and apply the threshold settings (serial instruments, any backend).
fn open_serial(
    cfg: &Config,
    psd_path: &Path,
    gpib_path: &Path,
) -> Result<(Psd, PulseSettings, String), DaemonError> {
    let psd = Psd::open(psd_path, cfg.delayer.baud)
        .map_err(|e| DaemonError::Delayer(format!("{}: {e}", psd_path.display())))?;
    let settings = pulse_settings(cfg);
    let mut gen = match cfg.threshold.mode {
        ThresholdMode::Manual => ThresholdGenerator::Manual,
        ThresholdMode::Hp8112a => ThresholdGenerator::Hp8112a {
            gpib: Prologix::open(gpib_path, cfg.threshold.baud)
                .map_err(|e| DaemonError::Threshold(format!("{}: {e}", gpib_path.display())))?,
            addr: cfg.threshold.address,
        },
    };
    let note = gen
        .apply(&settings)
        .map_err(|e| DaemonError::Threshold(e.to_string()))?;
    tracing::info!("threshold generator: {note}");
    if cfg.threshold.mode == ThresholdMode::Manual {
        tracing::warn!(
            "manual threshold generator: set V_th = {} V on the front panel; {note}",
            cfg.threshold.threshold_v
        );
    }
    let desc = format!(
        "{}: {} slope, high {:.2} V, low {:.2} V, width {:.1} ns, V_th {:.2} V",
        match cfg.threshold.mode {
            ThresholdMode::Manual => "manual (front panel)".to_string(),
            ThresholdMode::Hp8112a => format!("HP 8112A at GPIB {}", cfg.threshold.address),
        },
        format!("{:?}", settings.slope).to_lowercase(),
        settings.high_v,
        settings.low_v,
        settings.width_s * 1e9,
        cfg.threshold.threshold_v
    );
    Ok((psd, settings, desc))
}

fn acquisition<C: Camera>(
    cfg: &Config,
    psd: Psd,
    board: C,
    settings: PulseSettings,
) -> Acquisition<C> {
    let mut acq = Acquisition::new(
        psd,
        board,
        AcquisitionParams {
            frames_per_delay: 1,
            settle_frames: cfg.camera.settle_frames,
            frame_timeout: Duration::from_millis(cfg.camera.frame_timeout_ms),
        },
    );
    acq.threshold = Some(settings);
    acq.keep_trace = false;
    acq
}

fn run_until(
    opts: Options,
    stop: tokio::sync::watch::Receiver<bool>,
    ready: std::sync::mpsc::Sender<Ready>,
) -> Result<(), DaemonError> {
    let cfg = &opts.config;
    match cfg.camera.backend {
        Backend::Sim => {
            let scene_path = cfg.scene.file.as_ref().expect("checked: sim has a scene");
            let scene = hw_sim::scene::SceneConfig::load(scene_path)
                .map_err(|e| DaemonError::Scene(e.to_string()))?;
            let world =
                hw_sim::world::World::new(scene).map_err(|e| DaemonError::Scene(e.to_string()))?;
            let dir = std::env::temp_dir().join(format!(
                "pptofd-sim-{}-{}",
                std::process::id(),
                SIM_RUNS.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
            ));
            std::fs::create_dir_all(&dir)?;
            let bench = SimBench::start(world, &dir, cfg.sim.seed)
                .map_err(|e| DaemonError::Sim(e.to_string()))?;
            let (psd, settings, note) = open_serial(cfg, &bench.psd_path(), &bench.gpib_path())?;
            let link = bench.board.clone();
            let board = PmdBoard::open(crate::device::pmd::sim::SimLink(link.clone()))
                .map_err(|e| DaemonError::Board(e.to_string()))?;
            let world = bench.world.clone();
            let bench = Arc::new(Mutex::new(bench));
            let b = Bench {
                acq: acquisition(cfg, psd, board, settings),
                connect: Box::new(move || {
                    PmdBoard::open(crate::device::pmd::sim::SimLink(link.clone()))
                }),
                threshold_note: note,
            };
            let r = serve(opts, b, Some(world), Some(bench), stop, ready);
            let _ = std::fs::remove_dir_all(&dir);
            r
        }
        Backend::Usb => {
            let (psd, settings, note) = open_serial(cfg, &cfg.delayer.port, &cfg.threshold.port)?;
            let ids = [(cfg.camera.vid, cfg.camera.pid, "configured board")];
            let ctx = crate::device::pmd::usb::context()
                .map_err(|e| DaemonError::Board(e.to_string()))?;
            let link = move || crate::device::pmd::usb::RusbLink::open(&ctx, &ids);
            let board = open_with_backoff(link.clone(), Duration::from_secs(2))
                .map_err(|e| DaemonError::Board(e.to_string()))?;
            let b = Bench {
                acq: acquisition(cfg, psd, board, settings),
                connect: Box::new(move || {
                    link().map_err(BoardError::from).and_then(PmdBoard::open)
                }),
                threshold_note: note,
            };
            serve(opts, b, None, None, stop, ready)
        }
        Backend::V4l2 => v4l2_bench(opts, stop, ready),
    }
}

/// The UVC firmware variant: frames through V4L2, the same serial instruments.
#[cfg(feature = "v4l2")]
fn v4l2_bench(
    opts: Options,
    stop: tokio::sync::watch::Receiver<bool>,
    ready: std::sync::mpsc::Sender<Ready>,
) -> Result<(), DaemonError> {
    use crate::device::pmd::v4l2::V4l2Board;
    let cfg = &opts.config;
    let (psd, settings, note) = open_serial(cfg, &cfg.delayer.port, &cfg.threshold.port)?;
    let device = cfg.camera.device.clone();
    let board = V4l2Board::open(&device).map_err(|e| DaemonError::Board(e.to_string()))?;
    let b = Bench {
        acq: acquisition(cfg, psd, board, settings),
        connect: Box::new(move || {
            V4l2Board::open(&device).map_err(|e| BoardError::Capture(e.to_string()))
        }),
        threshold_note: note,
    };
    serve(opts, b, None, None, stop, ready)
}

#[cfg(not(feature = "v4l2"))]
fn v4l2_bench(
    opts: Options,
    _stop: tokio::sync::watch::Receiver<bool>,
    _ready: std::sync::mpsc::Sender<Ready>,
) -> Result<(), DaemonError> {
    Err(DaemonError::Unsupported(format!(
        "{}: [camera] backend = \"v4l2\": this pptofd was built without V4L2 support; \
         rebuild with `cargo build --release --features v4l2` (needs Debian's libclang-dev)",
        opts.config.origin.display()
    )))
}

static SIM_RUNS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);

/// The stage's setup from the config (and the simulated world's own curve on the sim).
fn stage_setup(cfg: &Config, world: Option<&hw_sim::world::World>) -> Result<Setup, DaemonError> {
    let reference: Vec<[f64; 2]> = match (&cfg.calibration.reference, world) {
        (Some(p), _) => {
            let a = crate::npy::read(p).map_err(|e| DaemonError::Scene(e.to_string()))?;
            if a.shape.len() != 2 || a.shape[1] != 2 {
                return Err(DaemonError::Scene(format!(
                    "{}: shape {:?}; allowed: N x 2 (lag s, value)",
                    p.display(),
                    a.shape
                )));
            }
            a.data.chunks_exact(2).map(|c| [c[0], c[1]]).collect()
        }
        (None, Some(w)) => {
            let grid = crate::cli::reference::lag_grid(w.source.default_window(), None)
                .map_err(|e| DaemonError::Scene(e.to_string()))?;
            crate::cli::reference::rows(&w.correlation, grid)
                .chunks_exact(2)
                .map(|c| [c[0], c[1]])
                .collect()
        }
        (None, None) => unreachable!("checked: a real bench has a reference"),
    };
    let (scene_toml, scene_d_o) = match &cfg.scene.file {
        Some(p) => {
            let text = std::fs::read_to_string(p)?;
            let parsed = hw_sim::scene::SceneConfig::parse(&text, p)
                .map_err(|e| DaemonError::Scene(e.to_string()))?;
            (Some(text), parsed.scene.depth_offset_m)
        }
        None => (None, 0.0),
    };
    Ok(Setup {
        estimator: match cfg.depth.estimator {
            EstimatorName::Ml => StageEstimator::Ml,
            EstimatorName::Paper => StageEstimator::Paper,
        },
        zero_offset: cfg.depth.offset == OffsetMode::Zero,
        reference,
        scene_toml,
        depth_offset_m: cfg.calibration.depth_offset_m.unwrap_or(scene_d_o),
        threads: cfg.depth.threads,
    })
}

/// The line of `[sweeps] start` in the config file (0 if it cannot be read).
fn locate_start(cfg: &Config) -> usize {
    std::fs::read_to_string(&cfg.origin)
        .map(|t| hw_sim::scene::locate(&t, "sweeps", 0, "start"))
        .unwrap_or(0)
}

/// Bind the socket: refuse if another daemon answers on it, replace a stale file.
fn bind(path: &Path, cfg: &Config) -> Result<tokio::net::UnixListener, DaemonError> {
    let fail = |message: String| DaemonError::Socket {
        path: path.to_owned(),
        message,
    };
    if std::os::unix::net::UnixStream::connect(path).is_ok() {
        return Err(fail("another daemon is listening on it".into()));
    }
    if path.exists() {
        std::fs::remove_file(path)
            .map_err(|e| fail(format!("cannot remove the stale socket: {e}")))?;
    }
    if let Some(dir) = path.parent() {
        if !dir.as_os_str().is_empty() && !dir.is_dir() {
            return Err(fail(format!(
                "its folder {} does not exist (systemd's RuntimeDirectory=pptof makes /run/pptof)",
                dir.display()
            )));
        }
    }
    let l = tokio::net::UnixListener::bind(path).map_err(|e| fail(e.to_string()))?;
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(cfg.socket_mode()))
        .map_err(|e| fail(format!("cannot set mode {}: {e}", cfg.daemon.socket_mode)))?;
    if !cfg.daemon.socket_group.is_empty() {
        let gid = crate::cli::doctor::group_id(&cfg.daemon.socket_group).ok_or_else(|| {
            fail(format!(
                "no group `{}` (create it: groupadd --system {})",
                cfg.daemon.socket_group, cfg.daemon.socket_group
            ))
        })?;
        std::os::unix::fs::chown(path, None, Some(gid)).map_err(|e| {
            fail(format!(
                "cannot give it to group {}: {e}",
                cfg.daemon.socket_group
            ))
        })?;
    }
    Ok(l)
}

/// The sample delays that can see the depth range of interest: the peak of
/// m(s) = a C(s - tau) + b sits at s = tau + x_peak, and a delay more than one main-lobe
/// width from every such peak sees no more than the lobe's tail.
fn window_of_interest(cfg: &Config, stage: &Stage) -> Option<(f64, f64)> {
    let [near, far] = cfg.depth.range_m?;
    let p = stage.placement()?;
    let (lo, hi) = p.path_bounds(near, far);
    let c = hw_sim::units::SPEED_OF_LIGHT;
    let r = stage.reference();
    let (peak, lobe) = (r.peak_lag(), r.main_lobe_width());
    Some((lo / c + peak - lobe, hi / c + peak + lobe))
}

fn serve<C: Camera + 'static>(
    opts: Options,
    bench: Bench<C>,
    world: Option<Arc<hw_sim::world::World>>,
    sim: Option<Arc<Mutex<SimBench>>>,
    mut stop: tokio::sync::watch::Receiver<bool>,
    ready: std::sync::mpsc::Sender<Ready>,
) -> Result<(), DaemonError> {
    let cfg = &opts.config;
    let setup = stage_setup(cfg, world.as_deref())?;
    let stage = Arc::new(Stage::new(setup.clone())?);
    let max_ps = bench.acq.psd.max_ps();
    let shared = Arc::new(Shared::new(
        match cfg.camera.backend {
            Backend::Sim => "sim",
            Backend::Usb => "usb",
            Backend::V4l2 => "v4l2",
        },
        bench.threshold_note.clone(),
        max_ps,
        cfg.camera.exposure_us,
    ));
    if let Some(f) = &cfg.sweeps.file {
        let sweeps = crate::sweeps::load(f, max_ps)?;
        let mut lib = shared.library.lock().expect("fresh");
        for s in sweeps {
            lib.insert(s.name.clone(), s);
        }
    }
    let first = if cfg.sweeps.start.is_empty() {
        None
    } else {
        let lib = shared.library.lock().expect("fresh");
        Some(lib.get(&cfg.sweeps.start).cloned().ok_or_else(|| {
            config::ConfigError::Invalid(Box::new(config::Located {
                path: cfg.origin.clone(),
                line: locate_start(cfg),
                table: "sweeps".into(),
                key: "start".into(),
                value: format!("{:?}", cfg.sweeps.start),
                allowed: format!(
                    "a sweep of {}: {}",
                    cfg.sweeps
                        .file
                        .as_ref()
                        .map_or(String::new(), |f| f.display().to_string()),
                    lib.keys().cloned().collect::<Vec<_>>().join(", ")
                ),
            }))
        })?)
    };
    let window = window_of_interest(cfg, &stage);
    if let Some((lo, hi)) = window {
        tracing::info!(
            "depth range {:?} m: sweeping only delays in {:.3}..{:.3} ns",
            cfg.depth.range_m.unwrap_or_default(),
            lo * 1e9,
            hi * 1e9
        );
    }
    let socket = opts
        .socket
        .clone()
        .unwrap_or_else(|| cfg.daemon.socket.clone());
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("pptofd-io")
        .enable_all()
        .build()?;
    let listener = {
        let _g = rt.enter();
        bind(&socket, cfg)?
    };
    let (control_tx, control_rx) = crossbeam_channel::unbounded::<Control>();
    let (stage_tx, stage_rx) = crossbeam_channel::bounded::<Handoff>(cfg.depth.queue);
    let (free_tx, free_rx) = crossbeam_channel::unbounded();
    let (frames_tx, _) = tokio::sync::broadcast::channel(cfg.daemon.client_queue);
    let (raw_tx, _) = tokio::sync::broadcast::channel(cfg.daemon.client_queue);
    let acq = AcqLoop {
        acq: bench.acq,
        connect: bench.connect,
        shared: shared.clone(),
        control: control_rx,
        to_stage: stage_tx,
        free: free_rx,
        raw_out: raw_tx.clone(),
        tuning: Tuning {
            frame_rate_hz: cfg.camera.frame_rate_hz,
            default_exposure_us: cfg.camera.exposure_us,
            min_period: Duration::from_millis(cfg.sweeps.min_period_ms),
            reopen: Duration::from_secs_f64(cfg.camera.reopen_s),
            window_s: window,
        },
        board_ok: true,
    };
    let acq_thread = std::thread::Builder::new()
        .name("pptof-acq".into())
        .spawn(move || acq.run())?;
    let workers = depth::spawn(
        cfg.depth.workers,
        stage.clone(),
        stage_rx,
        free_tx,
        shared.clone(),
        frames_tx.clone(),
    )?;
    shared.live().state = RunState::Idle;
    if let Some(s) = first {
        let _ = control_tx.send(Control::Start(s));
    }
    let ctx = Arc::new(server::Ctx {
        shared: shared.clone(),
        control: control_tx.clone(),
        frames: frames_tx,
        raw: raw_tx,
        setup,
        max_clients: cfg.daemon.max_clients,
        frame_rate_hz: cfg.camera.frame_rate_hz,
    });
    let notifier = opts.notifier.clone();
    let signals = opts.signals;
    let (clients_stop, clients_stop_rx) = tokio::sync::watch::channel(false);
    let socket_for_log = socket.clone();
    rt.block_on(async move {
        tokio::spawn(server::serve(listener, ctx, clients_stop_rx));
        if let Some(period) = notifier.watchdog_period() {
            let (n, sh) = (notifier.clone(), shared.clone());
            tokio::spawn(async move {
                let mut t = tokio::time::interval(period);
                loop {
                    t.tick().await;
                    // Only a live acquisition thread keeps the watchdog fed.
                    if sh.heartbeat_age_ms() < 2 * period.as_millis() as u64 + 5_000 {
                        let _ = n.notify("WATCHDOG=1");
                    }
                }
            });
        }
        tracing::info!(socket = %socket_for_log.display(), "pptofd ready");
        let _ = notifier.notify(&format!(
            "READY=1\nSTATUS=serving on {}",
            socket_for_log.display()
        ));
        let _ = ready.send(Ready {
            socket: socket_for_log.clone(),
            shared: shared.clone(),
            sim,
        });
        let why = wait_for_stop(&mut stop, signals).await;
        tracing::info!("stopping ({why})");
        let _ = notifier.notify("STOPPING=1\nSTATUS=stopping");
        shared.live().state = RunState::Stopping;
        shared
            .interrupt
            .store(true, std::sync::atomic::Ordering::Release);
        let _ = control_tx.send(Control::Shutdown);
        let _ = clients_stop.send(true);
        // Give the acquisition up to 1.5 s to abandon its delay and stop the board.
        let joined = tokio::task::spawn_blocking(move || acq_thread.join());
        if tokio::time::timeout(Duration::from_millis(1500), joined)
            .await
            .is_err()
        {
            tracing::warn!("the acquisition did not stop within 1.5 s; leaving it");
        }
        // Let the clients' tasks send their last event.
        tokio::time::sleep(Duration::from_millis(20)).await;
    });
    rt.shutdown_timeout(Duration::from_millis(200));
    drop(workers);
    let _ = std::fs::remove_file(&socket);
    tracing::info!("pptofd stopped");
    Ok(())
}

/// Wait for the external stop, or SIGTERM / SIGINT; returns what it was.
async fn wait_for_stop(
    stop: &mut tokio::sync::watch::Receiver<bool>,
    signals: bool,
) -> &'static str {
    use tokio::signal::unix::{signal, SignalKind};
    if !signals {
        let _ = stop.wait_for(|&s| s).await;
        return "asked to stop";
    }
    let (Ok(mut term), Ok(mut int)) = (
        signal(SignalKind::terminate()),
        signal(SignalKind::interrupt()),
    ) else {
        let _ = stop.wait_for(|&s| s).await;
        return "asked to stop";
    };
    tokio::select! {
        _ = term.recv() => "SIGTERM",
        _ = int.recv() => "SIGINT",
        _ = stop.wait_for(|&s| s) => "asked to stop",
    }
}
