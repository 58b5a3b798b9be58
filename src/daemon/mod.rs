//! `pptofd`: the service. It opens the bench (simulated in-process, or the real board and
//! serial instruments), loads the sweeps, starts the acquisition thread and the depth
//! workers, serves the Unix socket, tells systemd it is ready, and on SIGTERM or SIGINT
//! abandons the current delay, leaves the bench safe, removes its socket and exits.
//!
//! Threads: `pptof-acq` (blocking instrument I/O), `pptof-depth-N` and their helpers
//! `pptof-depth-N-K` (compute, under `SCHED_FIFO` where allowed: `realtime`), and a small
//! tokio runtime for the socket, signals and the watchdog (ARCHITECTURE.md).
//!
//! The wiring, every thread and channel and who may block on what, is the `wiring`
//! module's, built in one place and tabulated in its module comment.
//!
//! **Imports:** `stage`, `io::recording` and the layers below them, `pptof-base` and
//! `pptof-protocol`; the simulator only for the `[sim]` backend (`bench`, `prepare`, `setup`,
//! `wiring`). Never the client or the command line.

pub mod acquire;
mod bench;
pub mod calibration;
mod commands;
pub mod config;
mod ctx;
pub mod depth;
pub mod groups;
mod incoming;
pub mod judge;
pub mod lag;
mod listen;
pub mod logging;
pub mod notify;
mod prepare;
pub mod realtime;
mod refuse;
pub mod server;
mod session;
mod setup;
mod start;
pub mod state;
pub mod sweeps;
pub mod target;
mod wiring;

use bench::run_until;
use config::Config;
use hw_sim::bench::SimBench;
use notify::Notifier;
pub use prepare::check;
use state::Shared;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
pub use wiring::stuck_after;

/// Why the daemon could not start (or ended badly).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DaemonError {
    #[error("{0}")]
    Config(#[from] config::ConfigError),
    #[error("{0}")]
    Sweeps(#[from] sweeps::SweepError),
    #[error("scene: {0}")]
    Scene(String),
    /// The depth stage's files: the reference, the mask.
    #[error("{0}")]
    Setup(String),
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

/// What `run_until` reports once ready.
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
