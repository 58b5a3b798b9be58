//! The depth stage's threads (`pptof-depth-N`): take raw sweeps from the lock-free
//! hand-off, run the estimator (crate::stage), publish each depth frame to the clients and
//! hand the raw buffer back to the acquisition. Output frames come from a pool: a frame is
//! reused once no client holds it, so steady state allocates nothing.

use super::acquire::ToStage;
use super::state::{panic_message, DaemonThread, Live, RunningPlan, Shared};
use crate::acquisition::RawSweep;
use crate::depth::planner::measured::achieved;
use crate::stage::{DepthOutput, Stage, Worker};
use crossbeam_channel::{Receiver, Sender};
use pptof_protocol::status::FaultKind;
use pptof_protocol::wire::Drops;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use tokio::sync::broadcast;

/// A pool of output frames shared with the clients through `Arc`s.
#[derive(Default)]
struct Pool(Vec<Arc<DepthOutput>>);

impl Pool {
    /// A frame no client holds any more (or a new one).
    fn take(&mut self) -> Arc<DepthOutput> {
        match self.0.iter().position(|a| Arc::strong_count(a) == 1) {
            Some(i) => self.0.swap_remove(i),
            None => Arc::new(DepthOutput::default()),
        }
    }
}

/// Start `n` depth workers, under `SCHED_FIFO` at `priority` where allowed (0: the
/// ordinary scheduler); their helper threads inherit it.
pub fn spawn(
    n: usize,
    priority: u8,
    input: Receiver<ToStage>,
    free: Sender<RawSweep>,
    shared: Arc<Shared>,
    out: broadcast::Sender<Arc<DepthOutput>>,
) -> std::io::Result<Vec<std::thread::JoinHandle<()>>> {
    (0..n)
        .map(|k| {
            let (input, free, shared, out) =
                (input.clone(), free.clone(), shared.clone(), out.clone());
            std::thread::Builder::new()
                .name(format!("pptof-depth-{k}"))
                .spawn(move || {
                    scheduling(priority, &shared);
                    let end = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        work(input, free, &shared, out)
                    }));
                    // The hand-off closes when the acquisition ends (a shutdown); any other
                    // end is a thread lost.
                    if let Err(payload) = end {
                        shared.thread_ended(DaemonThread::Depth, &panic_message(&*payload));
                    }
                })
        })
        .collect()
}

/// The calling depth thread under `SCHED_FIFO` at `priority` (0: left as it is), or a
/// warning that says why not and how to allow it; either way the status says which.
fn scheduling(priority: u8, shared: &Shared) {
    if priority == 0 {
        return;
    }
    let result = super::realtime::set_current_thread(priority);
    shared.live().depth_scheduling = match &result {
        Ok(()) => format!("SCHED_FIFO priority {priority}"),
        Err(e) => format!("ordinary: real-time priority {priority} refused ({e})"),
    };
    match result {
        Ok(()) => tracing::info!("depth stage: SCHED_FIFO priority {priority}"),
        Err(e) => tracing::warn!(
            "depth stage: real-time priority {priority} refused ({e}); running at the \
             ordinary priority, where other work on these cores can hold a frame up by \
             milliseconds. Allow it with LimitRTPRIO={priority} in the systemd unit or \
             `ulimit -r {priority}`, or set [depth] realtime_priority = 0"
        ),
    }
}

/// The worker of the stage in the calibration slot now: `held` kept while its generation
/// is current, made anew when a calibration swapped the stage; `None` while uncalibrated.
fn current_worker<'a>(
    shared: &Shared,
    held: &'a mut Option<(u64, Worker)>,
) -> Option<&'a mut Worker> {
    let current = shared.calibration.get()?;
    let stage = current.stage.clone()?;
    if held.as_ref().is_none_or(|(g, _)| *g != current.generation) {
        *held = Some((current.generation, Worker::new(stage)));
    }
    held.as_mut().map(|(_, w)| w)
}

/// The worker's loop until the hand-off closes. A panic while a sweep is estimated is
/// caught: a counted fault with its message (state `faulted` until the next frame), the
/// sweep lost (counted as a stage error), the worker and its frame made anew. While the
/// daemon is uncalibrated, sweeps are counted (`sweeps_uncalibrated`) and returned.
fn work(
    input: Receiver<ToStage>,
    free: Sender<RawSweep>,
    shared: &Shared,
    out: broadcast::Sender<Arc<DepthOutput>>,
) {
    let mut held: Option<(u64, Worker)> = None;
    let mut pool = Pool::default();
    for job in input.iter() {
        let h = match job {
            ToStage::Sweep(h) => h,
            ToStage::Prepare(delays, size) => {
                let Some(worker) = current_worker(shared, &mut held) else {
                    continue;
                };
                // The first sweep's output frame, sized now.
                let mut frame = pool.take();
                if let Some(f) = Arc::get_mut(&mut frame) {
                    // A failure here recurs with the sweep itself, which reports it.
                    if let Err(e) = worker.prepare(&delays, size, f) {
                        tracing::debug!("depth stage: planning ahead: {e}");
                    }
                }
                pool.0.push(frame);
                continue;
            }
        };
        let Some(worker) = current_worker(shared, &mut held) else {
            shared.counters.uncalibrated.fetch_add(1, Ordering::Relaxed);
            let _ = free.send(h.raw);
            continue;
        };
        if shared.subscribers.frames.load(Ordering::Relaxed) == 0 {
            // Nobody reads depth frames: nothing is estimated (raw subscribers and
            // recorders had the sweep already), and the status counts it.
            shared
                .counters
                .not_estimated
                .fetch_add(1, Ordering::Relaxed);
            let _ = free.send(h.raw);
            continue;
        }
        let stage = worker.stage().clone();
        let mut frame = pool.take();
        let f = Arc::get_mut(&mut frame).expect("a pooled frame is unshared");
        let processed = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            worker.process(&h.raw, shared.wants_depth(), f)
        }));
        let processed = match processed {
            Ok(r) => r,
            Err(payload) => {
                shared.counters.stage_errors.fetch_add(1, Ordering::Relaxed);
                shared.thread_panicked(DaemonThread::Depth, &panic_message(&*payload));
                held = None;
                let _ = free.send(h.raw);
                continue;
            }
        };
        match processed {
            Ok(()) => {
                let c = &shared.counters;
                f.sequence = c.depth_frames.fetch_add(1, Ordering::Relaxed);
                f.timestamp_ns = crate::stage::clock::now_ns();
                f.sweep.clone_from(&h.sweep);
                f.drops = Drops {
                    board: c.board_drops.load(Ordering::Relaxed),
                    depth_stage: c.stage_drops.load(Ordering::Relaxed),
                    client: 0,
                };
                let status_plan = mark_plan(&stage, shared, f);
                {
                    // The frame's one hold of the live state (which the client tasks also
                    // take): the recovery, the latency, the first frame's note, the plan's
                    // achieved error.
                    let mut live = shared.live();
                    shared.recovered_in(&mut live, DaemonThread::Depth);
                    live.latencies.estimate.push(f.estimate_ms);
                    judge_first_frame(&mut live, f);
                    if let Some(run) = status_plan {
                        let current = live.sweep.as_deref() == Some(run.sweep.as_str());
                        if let Some(p) = live.plan.as_mut().filter(|_| current) {
                            p["achieved_m"] = serde_json::json!(f.achieved_m);
                        }
                    }
                }
                // No receiver is not an error: nobody is subscribed.
                shared.frame_ring.send(&c.client_drops, || {
                    let _ = out.send(frame.clone());
                });
                // What a target sweep plans from (the pool makes another frame meanwhile).
                *shared
                    .planning
                    .last_frame
                    .lock()
                    .unwrap_or_else(|p| p.into_inner()) = Some(frame.clone());
            }
            Err(e) => {
                shared.counters.stage_errors.fetch_add(1, Ordering::Relaxed);
                tracing::warn!("depth stage: {e}");
                shared.fault(FaultKind::Stage, e.to_string());
            }
        }
        pool.0.push(frame);
        let _ = free.send(h.raw);
    }
}

/// The first depth frame of each sweep run: a note in the log and the status when it
/// leaves almost no pixel valid (`super::judge`), cleared when a sweep's first frame does.
fn judge_first_frame(live: &mut Live, f: &DepthOutput) {
    if live.judged_sweep.as_deref() == Some(f.sweep.as_str()) {
        return;
    }
    live.judged_sweep = Some(f.sweep.clone());
    live.sweep_note = super::judge::first_frame_note(&f.sweep, &f.validity);
    if let Some(note) = &live.sweep_note {
        tracing::warn!("{note}");
    }
}

/// A target sweep's frame carries its plan and the error it achieves by its own bounds;
/// other frames carry neither. Returns the running plan a frame of its sweep was marked with
/// (for the status's plan).
fn mark_plan(stage: &Stage, shared: &Shared, f: &mut DepthOutput) -> Option<RunningPlan> {
    let running = shared
        .planning
        .target
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .clone();
    let Some(run) = running.filter(|r| r.sweep == f.sweep) else {
        f.plan = None;
        f.achieved_m = None;
        return None;
    };
    let target = &run.target;
    f.achieved_m = stage.placement().and_then(|p| {
        achieved(
            p,
            &f.path,
            &f.crlb,
            &f.validity,
            target.range_m,
            target.quantile,
        )
    });
    f.plan = Some(run.plan.clone());
    // A frame of this plan (not one of the sweep before it, still in the queue) that falls
    // short counts towards planning again.
    let of_plan = f.delays_ps == run.delays_ps && f.bench.used == run.raw_frames;
    if of_plan && target.replan_above > 0.0 {
        let short = f
            .achieved_m
            .is_some_and(|a| a > target.target_m * target.replan_above);
        if !short {
            shared.planning.streak.store(0, Ordering::Relaxed);
        } else if shared.planning.streak.fetch_add(1, Ordering::Relaxed) + 1 >= 3 {
            shared.planning.streak.store(0, Ordering::Relaxed);
            shared.planning.wanted.notify_one();
        }
    }
    Some(run)
}
