//! `pptof calibrate noise --live`: the sensor's noise model through the running daemon,
//! for a bench whose `[sensor] file` is not measured yet (the daemon then uses the
//! `[sensor]` keys' model).
//!
//! 1. Asks for the lens to be capped and runs a dark sweep: `--planes` raw frames, one per
//!    delay 10 ps apart (A + B, the light a pixel collects, does not depend on the
//!    delay, so the planes are repeated measurements of the same thing).
//! 2. Asks for the lens to be opened onto a steady scene and runs the flat sweep the same
//!    way.
//! 3. Fits the photon transfer (`crate::depth::photon_transfer`) to the two, leaving out
//!    the pixels the daemon flagged saturated in any frame. The daemon's A + B keeps the
//!    black level, so the dark offset measured is the board's own.
//! 4. Sends the model (`set_noise`): the daemon writes it whole to its `[sensor] file`
//!    and estimates with it from the next sweep on.
//!
//! Prints one line of JSON: the model, the pixels it was measured on and the daemon's
//! answer.

use super::live::{run_sweep, sweep_toml, CHUNK, SWEEP_NAME};
use super::noise::Args;
use crate::cli::live::{failed, SocketArg};
use crate::cli::CliError;
use crate::depth::photon_transfer::measure;
use pptof_protocol::wire::{Command, NoiseModel};
use std::io::BufRead;
use std::time::{Duration, Instant};

/// What each sweep needs of the bench, said before it runs.
const STEPS: [(&str, &str); 2] = [
    (
        "dark",
        "cap the lens so that no light reaches the sensor (the lamp may stay on)",
    ),
    (
        "flat",
        "open the lens onto a steady scene with a spread of brightness below saturation \
         (nothing moving)",
    ),
];

/// Wait for a line on stdin (Enter), or say why there will be none.
fn wait_for_enter(step: &str) -> Result<(), CliError> {
    let mut line = String::new();
    match std::io::stdin().lock().read_line(&mut line) {
        Ok(0) => Err(CliError::Input(format!(
            "stdin closed before the {step} sweep; press Enter when asked, or pass --no-wait"
        ))),
        Ok(_) => Ok(()),
        Err(e) => Err(CliError::Failed(format!("cannot read stdin: {e}"))),
    }
}

pub(super) fn run(a: &Args, socket: SocketArg) -> Result<(), CliError> {
    if !(2..=CHUNK).contains(&a.planes) {
        return Err(CliError::Input(format!(
            "--planes {}: allowed: 2 to {CHUNK} (one sweep each, within the daemon's memory \
             budget with a raw subscriber)",
            a.planes
        )));
    }
    if !(a.timeout.is_finite() && a.timeout > 0.0 && a.timeout <= 86_400.0) {
        return Err(CliError::Input(format!(
            "--timeout {}: allowed: above 0, at most 86400 s",
            a.timeout
        )));
    }
    let mut c = socket.connect()?;
    let status = c.status().map_err(failed)?;
    let Some(file) = status.calibration.noise_file.clone() else {
        return Err(CliError::Input(
            "the daemon's config has no [sensor] file: nowhere to keep a noise model (set \
             it, e.g. file = \"/var/lib/pptof/noise.toml\", and restart the daemon)"
                .into(),
        ));
    };
    let Some(in_use) = c.setup().map_err(failed)?.noise else {
        return Err(CliError::Input(
            "the daemon runs [sensor] noise = \"residual\" (each pixel's fit residual): it \
             has no noise model to calibrate"
                .into(),
        ));
    };
    let delays: Vec<f64> = (0..a.planes).map(|k| k as f64 * 0.01).collect();
    c.request(
        Command::LoadSweep {
            toml: sweep_toml(&delays, 1, status.exposure_us),
            file: "pptof calibrate noise --live".into(),
        },
        Duration::from_secs(10),
    )
    .map_err(failed)?;
    c.subscribe(&["raw"]).map_err(failed)?;
    let mut sums: Vec<Vec<f64>> = Vec::new();
    let mut size = (0, 0);
    let mut saturated = 0;
    for (step, what) in STEPS {
        if a.no_wait {
            eprintln!("pptof: {step} sweep: {what}");
        } else {
            eprintln!("pptof: {step} sweep: {what}, then press Enter");
            wait_for_enter(step)?;
        }
        eprintln!(
            "pptof: {step} sweep: {} frames at {} us ...",
            a.planes, status.exposure_us
        );
        let deadline = Instant::now() + Duration::from_secs_f64(a.timeout);
        let raw = run_sweep(&mut c, SWEEP_NAME, deadline, a.timeout)?;
        if sums.is_empty() {
            size = (raw.width, raw.height);
        } else if size != (raw.width, raw.height) {
            return Err(CliError::Failed(format!(
                "the frame size changed between the sweeps ({}x{} to {}x{})",
                size.0, size.1, raw.width, raw.height
            )));
        }
        // A pixel with a tap at full scale in any frame has a clipped variance: left out.
        let pixels = raw.width * raw.height;
        saturated += raw.saturated.iter().filter(|&&s| s).count();
        sums.push(
            raw.sum
                .iter()
                .enumerate()
                .map(|(i, &v)| {
                    if raw.saturated[i % pixels] {
                        f64::NAN
                    } else {
                        v as f64
                    }
                })
                .collect(),
        );
    }
    let _ = c.request(Command::Unsubscribe, Duration::from_secs(5));
    let pixels = size.0 * size.1;
    let t = measure(
        &sums[0],
        &sums[1],
        pixels,
        1,
        f64::INFINITY,
        in_use.quantized,
    )
    .map_err(|e| CliError::Failed(format!("the photon transfer: {e}")))?;
    t.model
        .check()
        .map_err(|e| CliError::Failed(format!("the measured model is impossible: {e}")))?;
    let comment = format!(
        "pptof calibrate noise --live: photon transfer of a dark and a flat sweep of {} frames \
         at {} us, {} and {} pixels",
        a.planes, status.exposure_us, t.pixels.0, t.pixels.1
    );
    let taken = c
        .request(
            Command::SetNoise {
                noise: NoiseModel {
                    electrons_per_dn: t.model.electrons_per_dn,
                    read_noise_e: t.model.read_noise_e,
                    dark_offset_dn: t.model.dark_offset_dn,
                    quantized: t.model.quantized,
                },
                comment,
            },
            Duration::from_secs(60),
        )
        .map_err(failed)?
        .unwrap_or_default();
    let mut line = super::noise::measured_json(&t);
    line.insert("pixels_saturated".into(), saturated.into());
    line.insert("planes".into(), a.planes.into());
    line.insert("noise_file".into(), file.display().to_string().into());
    line.insert("daemon".into(), taken);
    println!("{}", serde_json::Value::Object(line));
    Ok(())
}
