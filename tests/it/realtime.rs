//! The depth stage's threads under `SCHED_FIFO` ([depth] realtime_priority): the worker and
//! the helper it starts run at the configured priority where the process may use it, and
//! at the ordinary one where it may not or with 0, serving frames either way, and the
//! status says which. A test crate
//! of its own, since the threads are found by name in the process and another test's
//! daemon would have the same names.

use crate::bench;

use pptof::daemon::realtime;
use pptof_client::Client;
use std::time::Duration;

/// The threads of this process whose names start with `pptof-depth-`, with their kernel
/// ids.
fn depth_threads() -> Vec<(String, i32)> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc/self/task").unwrap() {
        let entry = entry.unwrap();
        let Ok(name) = std::fs::read_to_string(entry.path().join("comm")) else {
            continue; // the thread ended meanwhile
        };
        let name = name.trim_end().to_string();
        if name.starts_with("pptof-depth-") {
            let tid = entry.file_name().to_str().unwrap().parse().unwrap();
            found.push((name, tid));
        }
    }
    found.sort();
    found
}

#[test]
fn depth_threads_run_under_the_configured_real_time_priority() {
    // Whether this process may use SCHED_FIFO at all (root, CAP_SYS_NICE or RLIMIT_RTPRIO),
    // asked on a thread of its own.
    let allowed = std::thread::spawn(|| realtime::set_current_thread(7).is_ok())
        .join()
        .unwrap();
    for priority in [7u8, 0] {
        let dir = tempfile::tempdir().unwrap();
        let d = bench::spawn(
            dir.path(),
            &format!("[depth]\nthreads = 2\nrealtime_priority = {priority}\n"),
        );
        let mut c = Client::connect(&d.socket).unwrap();
        c.subscribe(&["validity"]).unwrap();
        // Frames are served whatever the scheduling.
        let f = c.next_frame(Duration::from_secs(20)).unwrap();
        assert_eq!((f.header.width, f.header.height), (80, 30));
        let threads = depth_threads();
        let names: Vec<&str> = threads.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(
            names,
            ["pptof-depth-0", "pptof-depth-0-0"],
            "worker and helper"
        );
        let want = if allowed && priority > 0 {
            (libc::SCHED_FIFO, i32::from(priority))
        } else {
            (libc::SCHED_OTHER, 0)
        };
        for (name, tid) in &threads {
            assert_eq!(
                realtime::of_thread(*tid).unwrap(),
                want,
                "{name} at realtime_priority = {priority} (SCHED_FIFO allowed here: {allowed})"
            );
        }
        // The status says the same.
        let said = c.status().unwrap().depth_scheduling;
        match (allowed, priority) {
            (_, 0) => assert_eq!(said, "ordinary"),
            (true, p) => assert_eq!(said, format!("SCHED_FIFO priority {p}")),
            (false, p) => assert!(
                said.starts_with(&format!("ordinary: real-time priority {p} refused (")),
                "{said}"
            ),
        }
        drop(c);
        d.shutdown().unwrap();
        // The threads are gone with the daemon.
        assert!(depth_threads().is_empty(), "{:?}", depth_threads());
    }
}
