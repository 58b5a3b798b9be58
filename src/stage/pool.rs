//! Helper threads that split one frame's pixels with a depth worker, kept alive from frame
//! to frame: unlike scoped threads spawned per frame, handing a frame to them allocates
//! nothing (a job waits in a mutex-guarded slot, and a condition variable wakes its
//! helper: futexes, no heap), so a worker on several cores still allocates nothing per
//! sweep in steady state.
//!
//! The frame is cut in blocks of [`FRAME_BLOCK`] pixels that the worker and its helpers
//! claim one at a time from a shared counter, so a thread slowed by other work on its core
//! takes fewer blocks instead of holding the frame up.
//!
//! A thread that has estimated a block also finishes it (the caller's `finish`: the depth
//! stage converts it to the wire's arrays and places its points), while the block is still
//! in its cache, instead of one thread going over the whole frame afterwards.
//!
//! A job carries raw pointers into the worker's sweep, outputs and scratch; the worker
//! blocks in [`Pool::run`] until every helper has reported its job done, so the pointed-to
//! data outlives every use, as with `std::thread::scope`.

use crate::depth::frame::{
    DepthFrame, Estimator, OutputSlices, Samples, Scratch, Sigma, FRAME_BLOCK,
};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};

/// One thread's share of a frame, as raw parts (valid until the worker receives its
/// `done`): the blocks it claims from `next`.
struct Job {
    est: *const Estimator,
    sweep_f32: *const f32,
    sweep_f64: *const f64,
    sweep_len: usize,
    pixels: usize,
    saturated: *const bool,
    /// The frame's sigma map (`pixels` values), or null for `sigma_const`.
    sigma_map: *const f64,
    /// The noise when there is no map: one for all pixels, or None for the residual.
    sigma_const: Option<f64>,
    out_path: *mut f64,
    out_amp: *mut f64,
    out_off: *mut f64,
    out_crlb: *mut f64,
    out_valid: *mut u8,
    scratch: *mut Scratch,
    /// The frame's next unclaimed block.
    next: *const AtomicUsize,
    /// The caller's finish for a block (see [`Pool::run`]): a monomorphised trampoline and
    /// the closure it calls.
    finish: (Trampoline, *const ()),
}

/// Calls the closure behind the data pointer with a block's first pixel and outputs.
type Trampoline = for<'a> unsafe fn(*const (), usize, &mut OutputSlices<'a>);

/// # Safety
/// `data` must point to a live `F`.
unsafe fn trampoline<F: Fn(usize, &mut OutputSlices) + Sync>(
    data: *const (),
    first: usize,
    out: &mut OutputSlices,
) {
    (*data.cast::<F>())(first, out)
}

// SAFETY: a job's pointers refer to data the sending worker keeps alive and does not touch
// (beyond its own disjoint chunk) until the helper has answered; each chunk is disjoint.
unsafe impl Send for Job {}

impl Job {
    /// Claim blocks of the frame and estimate them until none is left.
    ///
    /// # Safety
    /// The pointers must be valid for the lengths given, and every thread running a job on
    /// the same outputs must claim its blocks from the same counter (so no block is
    /// written twice).
    unsafe fn run(&self) {
        loop {
            let start = (*self.next).fetch_add(1, Ordering::Relaxed) * FRAME_BLOCK;
            if start >= self.pixels {
                return;
            }
            self.run_block(start, FRAME_BLOCK.min(self.pixels - start));
        }
    }

    /// This job's outputs for pixels `start..start + len`.
    ///
    /// # Safety
    /// As [`Job::run`]; the block is this thread's alone.
    unsafe fn outputs(&self, start: usize, len: usize) -> OutputSlices<'_> {
        OutputSlices {
            path_m: std::slice::from_raw_parts_mut(self.out_path.add(start), len),
            amplitude: std::slice::from_raw_parts_mut(self.out_amp.add(start), len),
            offset: std::slice::from_raw_parts_mut(self.out_off.add(start), len),
            crlb_m: std::slice::from_raw_parts_mut(self.out_crlb.add(start), len),
            validity: std::slice::from_raw_parts_mut(self.out_valid.add(start), len),
        }
    }

    /// Estimate pixels `start..start + len`, then finish them.
    ///
    /// # Safety
    /// As [`Job::run`]; the block is this thread's alone.
    unsafe fn run_block(&self, start: usize, len: usize) {
        let est = &*self.est;
        let sweep = if self.sweep_f32.is_null() {
            Samples::F64(std::slice::from_raw_parts(self.sweep_f64, self.sweep_len))
        } else {
            Samples::F32(std::slice::from_raw_parts(self.sweep_f32, self.sweep_len))
        };
        let saturated = (!self.saturated.is_null())
            .then(|| std::slice::from_raw_parts(self.saturated, self.pixels));
        let sigma = match (self.sigma_map.is_null(), self.sigma_const) {
            (false, _) => Sigma::PerPixel(std::slice::from_raw_parts(self.sigma_map, self.pixels)),
            (true, Some(s)) => Sigma::Constant(s),
            (true, None) => Sigma::Residual,
        };
        est.estimate_pixels(
            sweep,
            self.pixels,
            start,
            saturated,
            sigma,
            &mut *self.scratch,
            self.outputs(start, len),
        );
        let (call, data) = self.finish;
        call(data, start, &mut self.outputs(start, len));
    }
}

/// A helper's mailbox: the job to run, or the order to end.
#[derive(Default)]
struct Slot {
    job: Option<Job>,
    quit: bool,
}

/// What the helpers tell the worker: chunks finished, and whether one panicked.
#[derive(Default)]
struct Done {
    count: usize,
    panicked: bool,
}

struct Shared {
    slots: Vec<(Mutex<Slot>, Condvar)>,
    done: (Mutex<Done>, Condvar),
    /// The running frame's next unclaimed block.
    next: AtomicUsize,
}

/// The helpers of one worker.
pub struct Pool {
    shared: Arc<Shared>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Helper `k`'s life: wait for a job in its slot, run it, report it done; until told to
/// quit.
fn helper(sh: &Shared, k: usize) {
    loop {
        let job = {
            let (m, cv) = &sh.slots[k];
            let mut slot = lock(m);
            loop {
                if slot.quit {
                    return;
                }
                if let Some(j) = slot.job.take() {
                    break j;
                }
                slot = cv.wait(slot).unwrap_or_else(|p| p.into_inner());
            }
        };
        // SAFETY: see `Job`; the worker waits for this answer.
        let ok =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| unsafe { job.run() })).is_ok();
        let (m, cv) = &sh.done;
        let mut d = lock(m);
        d.count += 1;
        d.panicked |= !ok;
        cv.notify_one();
    }
}

impl Pool {
    /// `helpers` threads named `{name}-{k}`, all running when this returns.
    pub fn new(helpers: usize, name: &str) -> std::io::Result<Pool> {
        let shared = Arc::new(Shared {
            slots: (0..helpers).map(|_| Default::default()).collect(),
            done: Default::default(),
            next: AtomicUsize::new(0),
        });
        // Built first, so a failed spawn drops it and its Drop ends the helpers started.
        let mut pool = Pool {
            shared: shared.clone(),
            threads: Vec::new(),
        };
        for k in 0..helpers {
            let sh = shared.clone();
            pool.threads.push(
                std::thread::Builder::new()
                    .name(format!("{name}-{k}"))
                    .spawn(move || {
                        // Running: tell `new`, which waits for every helper.
                        {
                            let (m, cv) = &sh.done;
                            lock(m).count += 1;
                            cv.notify_one();
                        }
                        helper(&sh, k)
                    })?,
            );
        }
        // Every helper has started (and made its thread's one-off allocations) before the
        // pool takes a frame, so the first frame waits for none and allocates nothing.
        let (m, cv) = &shared.done;
        let mut d = lock(m);
        while d.count < helpers {
            d = cv.wait(d).unwrap_or_else(|p| p.into_inner());
        }
        *d = Done::default();
        drop(d);
        Ok(pool)
    }

    /// Threads a frame is split over: the helpers and the caller.
    pub fn threads(&self) -> usize {
        self.shared.slots.len() + 1
    }

    /// Estimate `out` from `sweep` on the caller's thread and the helpers; `scratch` holds
    /// one per thread. Each block is then passed to `finish(first pixel, its outputs)` on
    /// the thread that estimated it; blocks are disjoint, so `finish` may write the matching
    /// parts of other per-pixel arrays.
    #[allow(clippy::too_many_arguments)]
    pub fn run<F: Fn(usize, &mut OutputSlices) + Sync>(
        &self,
        est: &Estimator,
        sweep: Samples,
        saturated: Option<&[bool]>,
        sigma: Sigma,
        scratch: &mut [Scratch],
        out: &mut DepthFrame,
        finish: &F,
    ) {
        let pixels = out.width * out.height;
        let threads = self.threads().min(scratch.len()).max(1);
        let (f32p, f64p, sweep_len) = match sweep {
            Samples::F32(v) => (v.as_ptr(), std::ptr::null(), v.len()),
            Samples::F64(v) => (std::ptr::null(), v.as_ptr(), v.len()),
        };
        assert!(sweep_len >= pixels * est.delays(), "sweep shape");
        assert!(saturated.is_none_or(|s| s.len() >= pixels));
        let (sigma_map, sigma_const) = match sigma {
            Sigma::PerPixel(v) => {
                assert_eq!(v.len(), pixels, "one sigma per pixel");
                (v.as_ptr(), None)
            }
            Sigma::Constant(s) => (std::ptr::null(), Some(s)),
            Sigma::Residual => (std::ptr::null(), None),
        };
        assert!(
            out.path_m.len() == pixels
                && out.amplitude.len() == pixels
                && out.offset.len() == pixels
                && out.crlb_m.len() == pixels
                && out.validity.len() == pixels
        );
        self.shared.next.store(0, Ordering::Relaxed);
        // Every block, the caller's too, is made from these base pointers, so no borrow of
        // the whole arrays overlaps the helpers' blocks.
        let base = (
            out.path_m.as_mut_ptr(),
            out.amplitude.as_mut_ptr(),
            out.offset.as_mut_ptr(),
            out.crlb_m.as_mut_ptr(),
            out.validity.as_mut_ptr(),
        );
        let job = |sc: &mut Scratch| Job {
            est,
            sweep_f32: f32p,
            sweep_f64: f64p,
            sweep_len,
            pixels,
            saturated: saturated.map_or(std::ptr::null(), |s| s.as_ptr()),
            sigma_map,
            sigma_const,
            out_path: base.0,
            out_amp: base.1,
            out_off: base.2,
            out_crlb: base.3,
            out_valid: base.4,
            scratch: sc,
            next: &self.shared.next,
            finish: (trampoline::<F> as Trampoline, (finish as *const F).cast()),
        };
        let (mine, rest) = scratch.split_at_mut(1);
        let mut sent = 0;
        for (t, sc) in rest.iter_mut().enumerate().take(threads - 1) {
            let (m, cv) = &self.shared.slots[t];
            lock(m).job = Some(job(sc));
            cv.notify_one();
            sent += 1;
        }
        // SAFETY: every job claims its blocks from `self.shared.next`, reset above; the
        // arrays are `pixels` long (asserted) and outlive the helpers' jobs (awaited below).
        unsafe { job(&mut mine[0]).run() };
        let (m, cv) = &self.shared.done;
        let mut d = lock(m);
        while d.count < sent {
            d = cv.wait(d).unwrap_or_else(|p| p.into_inner());
        }
        let panicked = d.panicked;
        *d = Done::default();
        drop(d);
        assert!(!panicked, "a depth helper thread panicked");
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        for (m, cv) in &self.shared.slots {
            lock(m).quit = true;
            cv.notify_one();
        }
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
