//! One request turned into its reply: the commands of docs/socket-protocol.md, each
//! answered from the shared state or handed to the acquisition as a [`Control`].

use super::acquire::Control;
use super::ctx::{error, ok, Ctx, Sub};
use crate::stage::parse_outputs;
use pptof_protocol::wire::{Command, Reply, Request};
use std::sync::atomic::Ordering;
use tokio::sync::watch;

/// The reply to `req` from the client whose subscription `subs` holds.
/// Length: one arm per command of the protocol, each a few lines; split, the match would
/// only move.
pub(super) fn handle(ctx: &Ctx, req: Request, subs: &watch::Sender<Sub>) -> Reply {
    let id = req.id;
    let shared = &ctx.shared;
    let send = |c: Control, interrupt: bool| {
        if interrupt {
            shared.interrupt.store(true, Ordering::Release);
        }
        ctx.control.send(c).is_ok()
    };
    match req.command {
        Command::Status => ok(
            id,
            Some(serde_json::to_value(shared.status()).expect("status serialises")),
        ),
        Command::Start { sweep } => super::start::start(ctx, id, sweep, &send),
        Command::Stop => {
            if send(Control::Stop, true) {
                ok(id, None)
            } else {
                error(id, "shutting_down", "the acquisition has ended".into())
            }
        }
        Command::LoadSweep { toml, file } => {
            let path = std::path::Path::new(&file);
            match super::sweeps::parse_within(&toml, path, shared.max_ps, &ctx.budget) {
                Ok(sweeps) => {
                    // As at start and on SIGHUP, a sweep the depth range of interest leaves
                    // too few delays is loaded and refused when started; the reply says
                    // which, and why.
                    let outside: serde_json::Map<String, serde_json::Value> = sweeps
                        .iter()
                        .filter_map(|s| {
                            let e = s.check_window(ctx.window_s).err()?;
                            Some((s.name.clone(), e.into()))
                        })
                        .collect();
                    let names: Vec<String> = sweeps.iter().map(|s| s.name.clone()).collect();
                    let mut lib = shared.library.lock().unwrap_or_else(|p| p.into_inner());
                    for s in sweeps {
                        lib.insert(s.name.clone(), s);
                    }
                    let loaded = &shared.log_limits.loaded;
                    if let Some(left_out) = loaded.allow(super::logging::now_ms()) {
                        tracing::info!(
                            file = %super::logging::clean(&file),
                            left_out,
                            "loaded sweeps {}",
                            super::logging::clean(&names.join(", "))
                        );
                    }
                    ok(
                        id,
                        Some(serde_json::json!({ "loaded": names, "outside_range": outside })),
                    )
                }
                Err(e @ super::sweeps::SweepError::TooLarge { .. }) => {
                    error(id, "too_large", e.to_string())
                }
                Err(e) => error(id, "invalid_sweep", e.to_string()),
            }
        }
        Command::SetExposure { exposure_us } => {
            let limit = (1e6 / ctx.frame_rate_hz).min(50_000.0) as u32;
            if !(1..=limit).contains(&exposure_us) {
                return error(
                    id,
                    "bad_request",
                    format!("exposure_us {exposure_us}: allowed: 1 to {limit} (at most one frame at {} Hz, and 50000)", ctx.frame_rate_hz),
                );
            }
            shared.live().exposure_set_us = Some(exposure_us);
            if send(Control::SetExposure(exposure_us), false) {
                ok(id, None)
            } else {
                error(id, "shutting_down", "the acquisition has ended".into())
            }
        }
        Command::Subscribe { outputs } => match parse_outputs(&outputs) {
            Ok((wanted, raw)) => {
                if let Some(e) = raw.then(|| raw_too_large(ctx)).flatten() {
                    return error(id, "too_large", e);
                }
                if wanted.iter().any(|&w| w) && ctx.stage().is_none() {
                    let why = shared.calibration_status().note.unwrap_or_default();
                    return error(id, "uncalibrated", why);
                }
                let _ = subs.send(Sub { wanted, raw });
                ok(id, Some(serde_json::json!({ "outputs": outputs })))
            }
            Err(e) => error(id, "bad_request", e),
        },
        Command::Unsubscribe => {
            let _ = subs.send(Sub::default());
            ok(id, None)
        }
        Command::Setup => ok(
            id,
            Some(serde_json::to_value(&ctx.current().setup).expect("setup serialises")),
        ),
        Command::SetReference {
            reference,
            depth_offset_m,
        } => tokio::task::block_in_place(|| {
            super::calibration::take(&shared.calibration, &reference, depth_offset_m)
                .map(|r| ok(id, Some(r)))
                .unwrap_or_else(|(kind, e)| error(id, kind, e))
        }),
        Command::SetNoise { noise, comment } => tokio::task::block_in_place(|| {
            let noise = crate::depth::noise::SensorNoise::from(noise);
            super::calibration::take_noise(&shared.calibration, noise, &comment)
                .map(|r| ok(id, Some(r)))
                .unwrap_or_else(|(kind, e)| error(id, kind, e))
        }),
    }
}

/// Why a raw subscription would take the running sweep over the memory budget, if it would.
fn raw_too_large(ctx: &Ctx) -> Option<String> {
    let live = ctx.shared.live();
    let name = live.sweep.clone().unwrap_or_default();
    ctx.budget
        .check_raw(&name, live.delays_ps.len())
        .err()
        .map(|e| format!("{e}; stop or change the sweep, then subscribe to raw"))
}
