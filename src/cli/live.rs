//! The daemon's client commands: `pptof status`, `pptof watch` and `pptof sweep
//! load|start|stop`. Each takes `--socket PATH`.

use super::CliError;
use pptof_client::{Client, ClientError};
use pptof_protocol::wire::Command;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Where the daemon listens.
#[derive(Debug, Clone, clap::Args)]
pub struct SocketArg {
    /// The daemon's socket.
    #[arg(
        long,
        global = true,
        env = "PPTOF_SOCKET",
        default_value = crate::daemon::config::DEFAULT_SOCKET
    )]
    pub socket: PathBuf,
}

impl SocketArg {
    pub fn connect(&self) -> Result<Client, CliError> {
        Client::connect(&self.socket).map_err(failed)
    }
}

pub fn failed(e: ClientError) -> CliError {
    match e {
        ClientError::Refused { .. } => CliError::Input(e.to_string()),
        e => CliError::Failed(e.to_string()),
    }
}

#[derive(Debug, clap::Args)]
pub struct StatusArgs {
    #[command(flatten)]
    socket: SocketArg,
    /// Print the status as one line of JSON.
    #[arg(long)]
    json: bool,
}

fn ms(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.1} ms"))
}

pub fn status(a: StatusArgs) -> Result<(), CliError> {
    let s = a.socket.connect()?.status().map_err(failed)?;
    if a.json {
        println!("{}", serde_json::to_string(&s).expect("status serialises"));
        return Ok(());
    }
    let c = &s.counters;
    println!(
        "pptofd {} (protocol {}), backend {}, up {:.0} s",
        s.version, s.protocol, s.backend, s.uptime_s
    );
    println!(
        "state {:?}, sweep {} ({} delays), exposure {} us",
        s.state,
        s.sweep.as_deref().unwrap_or("none"),
        s.delays_ps.len(),
        s.exposure_us
    );
    println!("threshold: {}", s.threshold);
    if !s.depth_scheduling.is_empty() {
        println!("depth threads: {}", s.depth_scheduling);
    }
    println!("sweeps loaded: {}", s.sweeps.join(", "));
    println!(
        "sweeps {}, raw frames used {}, depth frames {}, sweeps not estimated (no client wanted depth) {}, clients {} ({} since start)",
        c.sweeps, c.frames, c.depth_frames, c.sweeps_not_estimated, c.clients, c.clients_total
    );
    println!(
        "raw frames discarded after delay changes: {} late (exposed before the acknowledgement), {} by settle_frames; bench time {:.1} s",
        c.raw_frames_discarded_late, c.raw_frames_discarded_settle, c.bench_seconds
    );
    println!(
        "dropped: board {} frames, depth stage {} sweeps, clients {} frames; stage errors {}, bad messages {}",
        c.board_drops, c.stage_drops, c.client_drops, c.stage_errors, c.bad_messages
    );
    let l = &s.latency;
    println!(
        "latency (median / max of the last {}): sweep {} / {}, estimate {} / {}, delivery {} / {}",
        l.sweep.count,
        ms(l.sweep.median_ms),
        ms(l.sweep.max_ms),
        ms(l.estimate.median_ms),
        ms(l.estimate.max_ms),
        ms(l.delivery.median_ms),
        ms(l.delivery.max_ms)
    );
    match &s.last_fault {
        Some(f) => println!(
            "faults {}; last at {:.1} s ({}, {}): {}",
            c.faults,
            f.at_s,
            f.kind,
            if f.recovered { "recovered" } else { "present" },
            f.message
        ),
        None => println!("faults 0"),
    }
    let cal = &s.calibration;
    if cal.calibrated {
        println!("calibration: calibrated, {}", cal.summary());
    } else {
        println!(
            "calibration: {}; sweeps not estimated meanwhile {}",
            cal.note.as_deref().unwrap_or("uncalibrated"),
            c.sweeps_uncalibrated
        );
    }
    if !cal.noise.is_empty() {
        println!("noise model: {}", cal.noise);
    }
    if let Some(note) = &s.sweep_note {
        println!("note: {note}");
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct WatchArgs {
    #[command(flatten)]
    socket: SocketArg,
    /// Seconds between lines.
    #[arg(long, default_value_t = 1.0)]
    interval: f64,
    /// Stop after this many lines (0: until interrupted).
    #[arg(long, default_value_t = 0)]
    count: u64,
}

/// Live rates and drops, one line per interval.
pub fn watch(a: WatchArgs) -> Result<(), CliError> {
    if !(a.interval >= 0.05 && a.interval <= 3600.0) {
        return Err(CliError::Input(format!(
            "--interval {}: allowed: 0.05 to 3600 s",
            a.interval
        )));
    }
    let mut c = a.socket.connect()?;
    let mut last = c.status().map_err(failed)?;
    let mut t_last = Instant::now();
    let mut n = 0;
    println!("  time   state     sweeps/s  depth/s  board-drops  stage-drops  client-drops  faults  estimate  delivery");
    while a.count == 0 || n < a.count {
        std::thread::sleep(Duration::from_secs_f64(a.interval));
        let s = c.status().map_err(failed)?;
        let dt = t_last.elapsed().as_secs_f64();
        t_last = Instant::now();
        let (p, q) = (&last.counters, &s.counters);
        println!(
            "{:6.1}  {:8}  {:8.2}  {:7.2}  {:11}  {:11}  {:12}  {:6}  {:>8}  {:>8}",
            s.uptime_s,
            format!("{:?}", s.state).to_lowercase(),
            (q.sweeps - p.sweeps) as f64 / dt,
            (q.depth_frames - p.depth_frames) as f64 / dt,
            q.board_drops,
            q.stage_drops,
            q.client_drops,
            q.faults,
            ms(s.latency.estimate.last_ms),
            ms(s.latency.delivery.last_ms),
        );
        last = s;
        n += 1;
    }
    Ok(())
}

#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    #[command(flatten)]
    socket: SocketArg,
    #[command(subcommand)]
    action: SweepAction,
}

#[derive(Debug, clap::Subcommand)]
enum SweepAction {
    /// Load (or replace) the sweeps of a TOML file; they are validated by the daemon
    /// against its delayer before anything moves.
    #[command(after_help = "Example: pptof sweep load config/sweeps/paper.toml\n\n\
        The file holds [[sweep]] tables (config/sweeps/paper.toml shows every scheme); a sweep \
        that the daemon's depth range leaves too few delays is loaded, named here, and refused \
        when started.")]
    Load {
        /// The sweeps file (TOML: [[sweep]] tables, each with its name and delays).
        file: PathBuf,
    },
    /// Start a sweep by name (default: the last one run).
    #[command(after_help = "Example: pptof sweep start lifimax-m16\n\n\
        `pptof status` lists the loaded sweeps; a running sweep is cut short within a frame.")]
    Start {
        /// The sweep's name, as loaded (`pptof status` lists them).
        name: Option<String>,
    },
    /// Stop sweeping (the current delay is abandoned).
    Stop,
}

pub fn sweep(a: SweepArgs) -> Result<(), CliError> {
    let mut c = a.socket.connect()?;
    let t = Duration::from_secs(10);
    match a.action {
        SweepAction::Load { file } => {
            let toml = std::fs::read_to_string(&file).map_err(|e| {
                CliError::Input(format!("cannot read sweeps {}: {e}", file.display()))
            })?;
            let r = c
                .request(
                    Command::LoadSweep {
                        toml,
                        file: file.display().to_string(),
                    },
                    t,
                )
                .map_err(failed)?;
            let r = r.unwrap_or_default();
            println!("loaded {}", r.get("loaded").cloned().unwrap_or_default());
            // Loaded, but the depth range of interest refuses them at `sweep start`.
            if let Some(outside) = r.get("outside_range").and_then(|v| v.as_object()) {
                for (name, why) in outside {
                    eprintln!(
                        "pptof: `{name}` cannot start under this daemon's depth range: {}",
                        why.as_str().unwrap_or_default()
                    );
                }
            }
        }
        SweepAction::Start { name } => {
            let r = c
                .request(Command::Start { sweep: name }, t)
                .map_err(failed)?;
            println!(
                "started {}",
                r.and_then(|v| v.get("sweep").cloned()).unwrap_or_default()
            );
        }
        SweepAction::Stop => {
            c.request(Command::Stop, t).map_err(failed)?;
            println!("stopped");
        }
    }
    Ok(())
}
