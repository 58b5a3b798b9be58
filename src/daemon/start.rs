//! `sweep start`: the named sweep (or the last one), a `scheme = "target"` sweep planned
//! first (`super::target`), checked against the memory budget and the depth range of
//! interest, then handed to the acquisition; the reply carries the plan.

use super::acquire::Control;
use super::server::{error, ok, Ctx};
use crate::socket::wire::Reply;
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
                        .last_frame
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .clone();
                    // Planning takes about a second: off the reactor's turn.
                    let planned = tokio::task::block_in_place(|| {
                        super::target::plan(&ctx.stage, last.as_deref(), &s, t)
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
            if let Err(e) = s.check_window(ctx.window_s) {
                return error(id, "out_of_range", e);
            }
            if let Some(p) = &plan {
                tracing::info!(sweep = %name, plan = %p, "target sweep planned");
            }
            shared.live().plan.clone_from(&plan);
            *shared.plan_target.lock().unwrap_or_else(|p| p.into_inner()) = match (&s.target, &plan)
            {
                (Some(t), Some(p)) => Some((name.clone(), t.clone(), Arc::new(p.clone()))),
                _ => None,
            };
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
