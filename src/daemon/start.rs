//! `sweep start`: the named sweep (or the last one), a `scheme = "target"` sweep planned
//! first (`super::target`), checked against the memory budget and the depth range of
//! interest, then handed to the acquisition; the reply carries the plan.

use super::acquire::Control;
use super::ctx::{error, ok, Ctx};
use super::state::RunningPlan;
use pptof_protocol::wire::Reply;
use std::sync::atomic::Ordering;
use std::sync::Arc;

/// The reply to `start` of `sweep`; `send` hands a command to the acquisition (true: it
/// interrupts the sweep running).
pub(super) fn start(
    ctx: &Ctx,
    id: u64,
    sweep: Option<String>,
    send: &dyn Fn(Control, bool) -> bool,
) -> Reply {
    let shared = &ctx.shared;
    let name = sweep.or_else(|| shared.live().sweep.clone());
    let lib = shared.library.lock().unwrap_or_else(|p| p.into_inner());
    let names = lib.keys().cloned().collect::<Vec<_>>().join(", ");
    let Some(name) = name else {
        return error(
            id,
            "unknown_sweep",
            format!("no sweep named and none ran yet; loaded: {names}"),
        );
    };
    match lib.get(&name).cloned() {
        Some(s) => {
            drop(lib);
            let (s, plan) = match &s.target {
                None => (s, None),
                Some(t) => {
                    let last = shared
                        .planning
                        .last_frame
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .clone();
                    // Planning takes about a second: off the reactor's turn.
                    let Some(stage) = ctx.stage() else {
                        let why = shared.calibration_status().note.unwrap_or_default();
                        return error(id, "cannot_plan", why);
                    };
                    let (now_us, set_us) = {
                        let l = shared.live();
                        (l.exposure_us, l.exposure_set_us)
                    };
                    let planned = tokio::task::block_in_place(|| {
                        super::target::plan(
                            &stage,
                            &ctx.plan_camera,
                            last.as_deref(),
                            now_us,
                            set_us,
                            &s,
                            t,
                        )
                    });
                    match planned {
                        Ok((s, info)) => (s, Some(info)),
                        Err(e) => return error(id, "cannot_plan", e),
                    }
                }
            };
            if let Err(e) = ctx.budget.check(&s) {
                return error(id, "too_large", e);
            }
            if shared.subscribers.raw.load(Ordering::Relaxed) > 0 {
                if let Err(e) = ctx.budget.check_raw(&s.name, s.delays.len()) {
                    return error(id, "too_large", e);
                }
            }
            if let Err(e) = s.check_window(ctx.window_s) {
                return error(id, "out_of_range", e);
            }
            if let Some(p) = &plan {
                let planned = &shared.log_limits.planned;
                if let Some(left_out) = planned.allow(super::logging::now_ms()) {
                    tracing::info!(sweep = %super::logging::clean(&name), plan = %p, left_out, "target sweep planned");
                }
            }
            shared.live().plan.clone_from(&plan);
            *shared
                .planning
                .target
                .lock()
                .unwrap_or_else(|p| p.into_inner()) = match (&s.target, &plan) {
                (Some(t), Some(p)) => Some(RunningPlan {
                    sweep: name.clone(),
                    target: t.clone(),
                    plan: Arc::new(p.clone()),
                    delays_ps: s.delays.iter().map(|d| d.0).collect(),
                    raw_frames: (s.delays.len() * s.frames_per_delay) as u64,
                }),
                _ => None,
            };
            shared.planning.streak.store(0, Ordering::Relaxed);
            if send(Control::Start(s), true) {
                let mut r = serde_json::json!({ "sweep": name });
                if let Some(p) = plan {
                    r["plan"] = p;
                }
                ok(id, Some(r))
            } else {
                error(id, "shutting_down", "the acquisition has ended".into())
            }
        }
        None => error(
            id,
            "unknown_sweep",
            format!("no sweep `{name}`; loaded: {names}"),
        ),
    }
}

/// Plan the running target sweep again when its frames asked for it (the depth stage sets
/// `planning.wanted` after three frames in a row achieved worse than the target allows), from
/// what the last of them measured; waits on that notification until the daemon stops.
pub(super) async fn replan_when_asked(ctx: Arc<Ctx>) {
    let send = |c: Control, interrupt: bool| {
        if interrupt {
            ctx.shared.interrupt.store(true, Ordering::Release);
        }
        ctx.control.send(c).is_ok()
    };
    loop {
        ctx.shared.planning.wanted.notified().await;
        let running = ctx
            .shared
            .planning
            .target
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .as_ref()
            .map(|p| p.sweep.clone());
        let Some(name) = running else { continue };
        let r = start(&ctx, 0, Some(name.clone()), &send);
        ctx.shared.counters.replans.fetch_add(1, Ordering::Relaxed);
        match r.error {
            None => {
                tracing::info!(sweep = %super::logging::clean(&name), "target sweep planned again: its frames fell short")
            }
            Some(e) => {
                tracing::warn!(sweep = %super::logging::clean(&name), "target sweep could not be planned again: {}", super::logging::clean(&e.message))
            }
        }
    }
}
