//! The `pptof` command line: offline tools on the simulated world and on files.
//!
//! Exit codes: 0 success; 2 bad input (arguments, files, scenes), with a message naming
//! what is wrong and what is allowed; 1 any other failure (a file that cannot be written,
//! an instrument that refuses, times out or is not there).
//!
//! **Imports:** every layer of this crate, `pptof-client` (each live command is a client of the
//! daemon), and the simulator (`simulate` and the scene-based tools).

mod ambiguity;
mod board;
mod calibrate;
mod cloud;
mod depth;
pub(crate) mod doctor;
mod frames;
mod live;
mod multipath;
mod plan;
mod psd;
mod pulsegen;
mod record_npy;
pub(crate) mod reference;
mod saturation;
mod simulate;
mod study;
mod view;

use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// The built-in default scene: the paper's Boehler-star bench at 25 cm.
pub const DEFAULT_SCENE: &str = include_str!("../../config/scenes/boehler-25cm.toml");
/// How the built-in scene is named in messages.
pub const DEFAULT_SCENE_NAME: &str = "config/scenes/boehler-25cm.toml (built in)";

/// The udev rules this version ships (udev/70-pptof.rules), as `pptof doctor` compares them.
pub fn doctor_rules() -> &'static str {
    doctor::UDEV_RULES
}

/// A command's failure, with the exit code it maps to.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    /// Bad input: exit code 2.
    #[error("{0}")]
    Input(String),
    /// Anything else: exit code 1.
    #[error("{0}")]
    Failed(String),
}

impl CliError {
    pub fn exit_code(&self) -> i32 {
        match self {
            CliError::Input(_) => 2,
            CliError::Failed(_) => 1,
        }
    }
}

impl From<hw_sim::scene::SceneError> for CliError {
    fn from(e: hw_sim::scene::SceneError) -> Self {
        CliError::Input(e.to_string())
    }
}

impl From<crate::io::npy::NpyError> for CliError {
    fn from(e: crate::io::npy::NpyError) -> Self {
        match e {
            crate::io::npy::NpyError::Io {
                action: "write", ..
            } => CliError::Failed(e.to_string()),
            _ => CliError::Input(e.to_string()),
        }
    }
}

#[derive(Debug, Parser)]
#[command(
    name = "pptof",
    version,
    about = "Pseudo-passive time-of-flight imaging: tools"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Write a source's correlation curve C(x) as float64 N x 2 (lag in seconds, value).
    #[command(after_help = "Example:\n  pptof reference --source lifimax --out lifimax.npy")]
    Reference(reference::Args),
    /// Simulate a delay sweep of a scene into NPY files.
    #[command(
        after_help = "Example:\n  pptof simulate --scene config/scenes/lifimax-25cm.toml --delays-ns 17.5,20.5,23.5,26.5 --out sweep"
    )]
    Simulate(simulate::Args),
    /// Estimate depth from a sweep (sweep.npy, delays.npy, reference.npy).
    #[command(
        after_help = "Example:\n  pptof depth --in sweep --geometry config/scenes/lifimax-25cm.toml --surfaces-m 0.1,1.0 --truth --out depth"
    )]
    Depth(depth::Args),
    /// The reference curve and the depth offset d_o from a sweep over a known plane.
    #[command(
        after_help = "Example:\n  pptof calibrate --live --plane config/scenes/calibration-plane.toml   (through the daemon; docs/calibrate.md)\n  pptof calibrate --in sweep --plane config/scenes/calibration-plane.toml --out cal"
    )]
    Calibrate(calibrate::Args),
    /// Read or set the picosecond delayer's delay.
    #[command(after_help = "Example:\n  pptof psd --port /dev/pptof-psd set 20.5ns")]
    Psd(psd::Args),
    /// Program or read the threshold generator (via a Prologix GPIB-USB controller).
    #[command(after_help = "Example:\n  pptof pulsegen --port /dev/pptof-gpib query")]
    Pulsegen(pulsegen::Args),
    /// The PMD boards on the USB bus.
    #[command(after_help = "Example:\n  pptof board --list")]
    Board(board::Args),
    /// Plan a sweep: the delays and frames per delay that reach a depth precision in the
    /// fewest raw frames, written as a sweep file.
    #[command(
        after_help = "Example:\n  pptof plan --scene config/scenes/lifimax-25cm.toml --range-m 0.24,0.28 --target-mm 20 --out planned.toml"
    )]
    Plan(plan::Args),
    /// Reproduce the paper's studies: CSV tables, PNG plots and a summary.md.
    #[command(
        after_help = "Example:\n  pptof study rmse --out studies   (`pptof study all --out studies` runs every one)"
    )]
    Study(study::Args),
    /// The daemon's state, counters, latencies and last fault.
    #[command(after_help = "Example:\n  pptof status --json")]
    Status(live::StatusArgs),
    /// Live rates and drops from the daemon, one line per interval.
    #[command(after_help = "Example:\n  pptof watch --interval 1 --count 10")]
    Watch(live::WatchArgs),
    /// Load, start or stop the daemon's sweeps.
    #[command(
        after_help = "Example:\n  pptof sweep load config/sweeps/paper.toml && pptof sweep start lifimax-m16"
    )]
    Sweep(live::SweepArgs),
    /// Grab depth frames from the daemon: depth.npy, depth.png (16-bit mm), cloud.ply, ...
    #[command(after_help = "Example:\n  pptof grab -n 5 --out first")]
    Grab(frames::GrabArgs),
    /// Record raw sweeps from the daemon into a file.
    #[command(after_help = "Example:\n  pptof record -n 10 --out session.pptof")]
    Record(frames::RecordArgs),
    /// Run a recording through the daemon's depth stage into files.
    #[command(after_help = "Example:\n  pptof replay session.pptof --out replayed")]
    Replay(frames::ReplayArgs),
    /// Check the board, the serial instruments, udev, the group and the daemon.
    #[command(
        after_help = "Example:\n  pptof doctor   (pptof doctor --royale for a camera through pmd's Royale SDK)"
    )]
    Doctor(doctor::Args),
    /// A live viewer of the daemon as a local web page (depth, amplitude, CRLB, validity,
    /// points; figures; start and stop).
    #[command(after_help = "Example:\n  pptof view   (then open the address it prints)")]
    View(view::ViewArgs),
}

/// Run the command line; returns the process exit code.
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return code;
        }
    };
    quiet_on_closed_output();
    // Past a file-size limit (`ulimit -f`) a write then fails with EFBIG, which names the
    // file, instead of the process dying silently by SIGXFSZ.
    // SAFETY: setting a signal's disposition to SIG_IGN, before any thread is started.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    let run = std::panic::AssertUnwindSafe(|| run(cli.command));
    let result = match std::panic::catch_unwind(run) {
        Ok(r) => r,
        Err(payload) if closed_output(payload.as_ref()) => return 0,
        Err(payload) => std::panic::resume_unwind(payload),
    };
    match result {
        Ok(()) => 0,
        Err(e) => {
            let msg = e.to_string();
            if !msg.is_empty() {
                eprintln!("pptof: {msg}");
            }
            e.exit_code()
        }
    }
}

/// Whether a panic is std's print macros finding their reader gone (EPIPE, os error 32):
/// `pptof watch | head -1` once `head` has its line.
fn closed_output(payload: &(dyn std::any::Any + Send)) -> bool {
    let text = payload
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| payload.downcast_ref::<&str>().copied())
        .unwrap_or("");
    text.starts_with("failed printing to std") && text.contains("(os error 32)")
}

/// A closed stdout or stderr ends any command quietly with status 0 (`main` catches the
/// panic); every other panic is reported as before.
fn quiet_on_closed_output() {
    let report = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !closed_output(info.payload()) {
            report(info)
        }
    }));
}

/// Run one subcommand.
fn run(command: Command) -> Result<(), CliError> {
    match command {
        Command::Reference(a) => reference::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Depth(a) => depth::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::Psd(a) => psd::run(a),
        Command::Pulsegen(a) => pulsegen::run(a),
        Command::Board(a) => board::run(a),
        Command::Plan(a) => plan::run(a),
        Command::Study(a) => study::run(a),
        Command::Status(a) => live::status(a),
        Command::Watch(a) => live::watch(a),
        Command::Sweep(a) => live::sweep(a),
        Command::Grab(a) => frames::grab(a),
        Command::View(a) => view::view(a),
        Command::Record(a) => frames::record(a),
        Command::Replay(a) => frames::replay(a),
        Command::Doctor(a) => doctor::run(a),
    }
}

/// Make `dir` (and parents) for output.
fn ensure_dir(dir: &std::path::Path) -> Result<(), CliError> {
    std::fs::create_dir_all(dir)
        .map_err(|e| CliError::Failed(format!("cannot create {}: {e}", dir.display())))
}

/// The scene at `path`, or the built-in default.
fn load_scene(path: Option<&PathBuf>) -> Result<hw_sim::scene::SceneConfig, CliError> {
    Ok(match path {
        Some(p) => hw_sim::scene::SceneConfig::load(p)?,
        None => hw_sim::scene::SceneConfig::parse(
            DEFAULT_SCENE,
            std::path::Path::new(DEFAULT_SCENE_NAME),
        )?,
    })
}
