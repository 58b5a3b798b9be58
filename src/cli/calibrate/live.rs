//! `pptof calibrate --live --plane SCENE.toml`: the reference calibration through the
//! running daemon, for a bench that has none yet (the daemon starts uncalibrated where its
//! `[calibration] reference` file does not exist).
//!
//! 1. Subscribes to raw sweeps and runs the calibration delays (`--delays-ns`, default 201
//!    over 0-50 ns) as sweeps of at most [`CHUNK`] delays, so that each fits the daemon's
//!    memory budget with a raw subscriber (201 delays of 640 x 240 would not at the
//!    default 1024 MB); or one sweep of the daemon's, whole (`--sweep`).
//! 2. Joins the raw sweeps, leaves out the pixels the daemon flagged saturated in any
//!    frame, and subtracts the black level of the daemon's noise model from A + B.
//! 3. Calibrates against the plane's geometry as `pptof calibrate --in` does.
//! 4. Sends the curve and d_o (`set_reference`): the daemon writes them whole to its
//!    reference file and estimates with them from the next sweep on.
//!
//! Prints one line of JSON: d_o, the pixels used, the rows, and where the daemon wrote them.

use super::{check_plane, plane_paths, CliError};
use crate::acquisition::RawSweep;
use crate::cli::live::{failed, SocketArg};
use crate::depth::calibration::calibrate;
use crate::io::recording::raw_sweep;
use pptof_protocol::wire::{Command, Kind};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Most delays in one of the sweeps the calibration runs.
pub const CHUNK: usize = 40;

/// The name the calibration's sweeps are loaded under (each replaces the last).
pub(super) const SWEEP_NAME: &str = "pptof-calibrate";

/// The live calibration's arguments, once clap has checked them.
pub(super) struct Live {
    pub plane: PathBuf,
    pub bin_ps: f64,
    pub sum_range: (f64, f64),
    pub delays_ns: String,
    pub frames_per_delay: usize,
    pub sweep: Option<String>,
    pub timeout: f64,
    pub socket: SocketArg,
}

/// `START,WIDTH,COUNT` (ns) as delays on the 10 ps grid, distinct and within 0-50 ns.
fn uniform_delays(text: &str) -> Result<Vec<f64>, CliError> {
    let bad = || {
        CliError::Input(format!(
            "--delays-ns {text}: allowed: START,WIDTH,COUNT with 0 <= START, START + WIDTH <= \
             50 ns, 8 <= COUNT <= 5000, at least 10 ps apart (e.g. 0,50,201)"
        ))
    };
    let v: Vec<&str> = text.split(',').map(str::trim).collect();
    let [start, width, count] = v[..] else {
        return Err(bad());
    };
    let (start, width): (f64, f64) = (
        start.parse().map_err(|_| bad())?,
        width.parse().map_err(|_| bad())?,
    );
    let count: usize = count.parse().map_err(|_| bad())?;
    if !(start.is_finite() && width.is_finite() && start >= 0.0 && width > 0.0)
        || start + width > 50.0
        || !(8..=5000).contains(&count)
        || width / ((count - 1) as f64) < 0.01
    {
        return Err(bad());
    }
    Ok((0..count)
        .map(|k| {
            let ns = start + width * k as f64 / (count - 1) as f64;
            (ns * 100.0).round() / 100.0
        })
        .collect())
}

/// A calibration sweep's TOML: `delays` (ns) at `frames` frames each, run once.
pub(super) fn sweep_toml(delays: &[f64], frames: usize, exposure_us: u32) -> String {
    let list: Vec<String> = delays.iter().map(|d| format!("{d:.2}")).collect();
    format!(
        "[[sweep]]\nname = \"{SWEEP_NAME}\"\nscheme = \"explicit\"\ndelays_ns = [{}]\n\
         frames_per_delay = {frames}\nexposure_us = {exposure_us}\nrepeat = 1\n",
        list.join(", ")
    )
}

/// Start `name` and wait (until `deadline`) for its raw sweep; a sweep of another name (one
/// cut short by the start) is passed over.
pub(super) fn run_sweep(
    c: &mut pptof_client::Client,
    name: &str,
    deadline: Instant,
    timeout_s: f64,
) -> Result<RawSweep, CliError> {
    c.request(
        Command::Start {
            sweep: Some(name.to_string()),
        },
        Duration::from_secs(30),
    )
    .map_err(failed)?;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            let _ = c.request(Command::Stop, Duration::from_secs(5));
            return Err(CliError::Failed(format!(
                "the calibration did not finish within {timeout_s} s (see `pptof status`)"
            )));
        }
        let m = c.next_message(Some(left)).map_err(failed)?;
        match m.kind {
            Kind::Raw => {
                let (got, sweep) = raw_sweep(&m).map_err(|e| {
                    CliError::Failed(format!("the daemon's raw sweep is malformed: {e}"))
                })?;
                c.recycle(m.payload);
                if got == name {
                    return Ok(sweep);
                }
            }
            Kind::Event => eprintln!("pptof: {}", m.header),
            _ => {}
        }
    }
}

pub(super) fn run(a: Live) -> Result<(), CliError> {
    let input = CliError::Input;
    if !(a.bin_ps.is_finite() && a.bin_ps > 0.0) {
        return Err(input(format!(
            "--bin-ps {}: allowed: a positive width",
            a.bin_ps
        )));
    }
    if !(a.timeout.is_finite() && a.timeout > 0.0 && a.timeout <= 86_400.0) {
        return Err(input(format!(
            "--timeout {}: allowed: above 0, at most 86400 s",
            a.timeout
        )));
    }
    // The plane first: a wrong file is said before the bench moves.
    let plane = hw_sim::scene::SceneConfig::load(&a.plane)?;
    let chunks: Vec<Vec<f64>> = match &a.sweep {
        Some(_) => Vec::new(),
        None => {
            // Near-equal parts of at most CHUNK delays (each a sweep of at least 2).
            let all = uniform_delays(&a.delays_ns)?;
            let parts = all.len().div_ceil(CHUNK);
            let size = all.len().div_ceil(parts);
            all.chunks(size).map(<[f64]>::to_vec).collect()
        }
    };
    if !(1..=1000).contains(&a.frames_per_delay) {
        return Err(input(format!(
            "--frames-per-delay {}: allowed: 1 to 1000",
            a.frames_per_delay
        )));
    }
    let mut c = a.socket.connect()?;
    let status = c.status().map_err(failed)?;
    if let Some(name) = a.sweep.as_ref().filter(|n| !status.sweeps.contains(n)) {
        return Err(input(format!(
            "--sweep {name}: the daemon has no such sweep; loaded: {}",
            status.sweeps.join(", ")
        )));
    }
    let setup = c.setup().map_err(failed)?;
    let dark = setup.noise.map_or(0.0, |n| n.dark_offset_dn);
    c.subscribe(&["raw"]).map_err(failed)?;
    let deadline = Instant::now() + Duration::from_secs_f64(a.timeout);
    let raw = match &a.sweep {
        Some(name) => {
            eprintln!(
                "pptof: running sweep `{name}` over the plane {} ...",
                a.plane.display()
            );
            run_sweep(&mut c, name, deadline, a.timeout)?
        }
        None => {
            let mut joined: Option<RawSweep> = None;
            for (k, chunk) in chunks.iter().enumerate() {
                eprintln!(
                    "pptof: calibration sweep {}/{}: {} delays {:.2}-{:.2} ns x {} frames over the plane {} ...",
                    k + 1,
                    chunks.len(),
                    chunk.len(),
                    chunk[0],
                    chunk[chunk.len() - 1],
                    a.frames_per_delay,
                    a.plane.display()
                );
                let text = sweep_toml(chunk, a.frames_per_delay, status.exposure_us);
                c.request(
                    Command::LoadSweep {
                        toml: text,
                        file: "pptof calibrate --live".into(),
                    },
                    Duration::from_secs(10),
                )
                .map_err(failed)?;
                let part = run_sweep(&mut c, SWEEP_NAME, deadline, a.timeout)?;
                joined = Some(match joined {
                    None => part,
                    Some(mut j) => {
                        if (j.width, j.height) != (part.width, part.height) {
                            return Err(CliError::Failed(format!(
                                "the frame size changed during the calibration ({}x{} to {}x{})",
                                j.width, j.height, part.width, part.height
                            )));
                        }
                        j.delays.extend(part.delays);
                        j.diff.extend(part.diff);
                        j.sum.extend(part.sum);
                        for (s, p) in j.saturated.iter_mut().zip(&part.saturated) {
                            *s |= *p;
                        }
                        j
                    }
                });
            }
            joined.expect("at least 8 delays")
        }
    };
    let _ = c.request(Command::Unsubscribe, Duration::from_secs(5));
    let (w, h, m) = (raw.width, raw.height, raw.delays.len());
    check_plane(&plane, &a.plane, (w, h))?;
    eprintln!("pptof: {m} delays over {w} x {h} pixels; calibrating ...");
    let diff: Vec<f64> = raw.diff.iter().map(|&v| v as f64).collect();
    let sum: Vec<f64> = raw.sum.iter().map(|&v| v as f64 - dark).collect();
    let delays: Vec<f64> = raw.delays.iter().map(|d| d.seconds()).collect();
    // A pixel with a tap at full scale in any frame has no true ratio: left out.
    let mut paths = plane_paths(&plane);
    for (p, _) in paths.iter_mut().zip(&raw.saturated).filter(|(_, &s)| s) {
        *p = f64::NAN;
    }
    let saturated = raw.saturated.iter().filter(|&&s| s).count();
    let cal =
        calibrate(&diff, &sum, &delays, &paths, a.bin_ps * 1e-12, a.sum_range).map_err(|e| {
            CliError::Failed(format!("the calibration over {}: {e}", a.plane.display()))
        })?;
    let rows: Vec<[f64; 2]> = cal
        .reference
        .lags()
        .iter()
        .zip(cal.reference.values())
        .map(|(&x, &y)| [x, y])
        .collect();
    let taken = c
        .request(
            Command::SetReference {
                reference: rows,
                depth_offset_m: cal.depth_offset_m,
            },
            Duration::from_secs(60),
        )
        .map_err(failed)?
        .unwrap_or_default();
    println!(
        "{}",
        serde_json::json!({
            "depth_offset_m": cal.depth_offset_m,
            "sweeps": chunks.len().max(1),
            "pixels_used": cal.pixels_used,
            "delays": m,
            "black_level_dn": dark,
            "pixels_saturated": saturated,
            "daemon": taken,
        })
    );
    Ok(())
}
