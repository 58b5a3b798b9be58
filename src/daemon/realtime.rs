//! Real-time scheduling for the depth stage's threads.
//!
//! Under the ordinary scheduler a depth thread shares the cores with whatever else runs:
//! the simulated board rendering the next sweep, a compiler, a browser. On the simulated
//! bench a frame's estimate then lost milliseconds waiting for a core (the worker's CPU
//! time half its wall time; docs/socket-protocol.md), most likely because the woken
//! helper was placed on the worker's own core and preempted it while another thread held
//! the other core. Under `SCHED_FIFO` a woken depth thread goes to a core running ordinary
//! work and takes it at once, and no ordinary thread preempts it; a sweep's estimate is a
//! few milliseconds of work, after which the threads block again, and the kernel's
//! real-time throttling (95 % of each second by default) bounds it in any case.
//!
//! Threads inherit their creator's policy, so a worker that sets it before it starts its
//! helper threads (`crate::stage::pool`) has them under it too.

/// Put the calling thread under `SCHED_FIFO` at `priority` (1..=99), or, with 0, under
/// the ordinary policy (`SCHED_OTHER`).
///
/// Refused (`EPERM`) unless the process may: root, `CAP_SYS_NICE`, or an `RLIMIT_RTPRIO`
/// of at least `priority` (systemd's `LimitRTPRIO=`, the shell's `ulimit -r`).
pub fn set_current_thread(priority: u8) -> std::io::Result<()> {
    let (policy, priority) = match priority {
        0 => (libc::SCHED_OTHER, 0),
        p => (libc::SCHED_FIFO, i32::from(p.min(99))),
    };
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pid 0 is the calling thread; `param` is a valid sched_param.
    if unsafe { libc::sched_setscheduler(0, policy, &param) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The policy and priority of thread `tid` (a kernel thread id, as under
/// `/proc/self/task`): `(libc::SCHED_FIFO, 10)`, `(libc::SCHED_OTHER, 0)`, ...
pub fn of_thread(tid: i32) -> std::io::Result<(i32, i32)> {
    // SAFETY: a plain query of a thread's scheduling policy.
    let policy = unsafe { libc::sched_getscheduler(tid) };
    if policy < 0 {
        return Err(std::io::Error::last_os_error());
    }
    let mut param = libc::sched_param { sched_priority: 0 };
    // SAFETY: as above; the kernel writes `param`, a valid sched_param.
    if unsafe { libc::sched_getparam(tid, &mut param) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok((policy, param.sched_priority))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The calling thread's kernel id.
    fn gettid() -> i32 {
        // SAFETY: gettid has no arguments and cannot fail.
        unsafe { libc::gettid() }
    }

    #[test]
    fn a_thread_set_to_fifo_reports_it_and_its_children_inherit_it() {
        std::thread::spawn(|| match set_current_thread(7) {
            Ok(()) => {
                assert_eq!(of_thread(gettid()).unwrap(), (libc::SCHED_FIFO, 7));
                let child = std::thread::spawn(|| of_thread(gettid()).unwrap());
                assert_eq!(child.join().unwrap(), (libc::SCHED_FIFO, 7));
                set_current_thread(0).unwrap();
                assert_eq!(of_thread(gettid()).unwrap(), (libc::SCHED_OTHER, 0));
            }
            // Not permitted here: the refusal says so, and nothing changed.
            Err(e) => {
                assert_eq!(e.raw_os_error(), Some(libc::EPERM), "{e}");
                assert_eq!(of_thread(gettid()).unwrap(), (libc::SCHED_OTHER, 0));
            }
        })
        .join()
        .unwrap();
    }
}
