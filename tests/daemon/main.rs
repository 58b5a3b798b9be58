//! pptofd end to end on the simulated bench, in process and as a process, one file per
//! subject: depth against the ground truth (depth), injected faults (faults), the socket
//! under abuse and load (socket), the process under systemd and its client commands
//! (process), what the client tools write (outputs), recordings (recording), config files
//! (config), and what a lab PC installs (install). One test crate,
//! so the daemon and its bench are linked once.

use pptof::daemon::config::Config;
use pptof::daemon::notify::Notifier;
use pptof::daemon::state::Status;
use pptof::daemon::{Handle, Options};
use pptof::depth::Validity;
use pptof::socket::client::{Client, ClientError};
use pptof::socket::wire::{self, Command, Kind};
use std::io::{Read, Write};
use std::os::unix::net::{UnixDatagram, UnixStream};
use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

#[path = "../bench/mod.rs"]
mod bench;
use bench::{bench_files, spawn, spawn_file, truth, try_spawn_file, LIFIMAX};

/// A fault injected into the simulated bench.
type Inject = Box<dyn Fn(&hw_sim::bench::SimBench)>;

const ALL: [&str; 5] = ["depth", "path", "amplitude", "validity", "crlb"];
const T: Duration = Duration::from_secs(20);

/// The status once `pred` holds, or a panic with the last status after `T`.
fn wait_status(
    c: &mut Client,
    what: &str,
    pred: impl Fn(&pptof::daemon::state::Status) -> bool,
) -> pptof::daemon::state::Status {
    let t0 = Instant::now();
    loop {
        let s = c.status().unwrap();
        if pred(&s) {
            return s;
        }
        assert!(t0.elapsed() < T, "{what}: {s:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A daemon process, killed if the test ends early (a panic must not leave it running).
struct Reaper(std::process::Child);

impl Drop for Reaper {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl std::ops::Deref for Reaper {
    type Target = std::process::Child;
    fn deref(&self) -> &Self::Target {
        &self.0
    }
}

impl std::ops::DerefMut for Reaper {
    fn deref_mut(&mut self) -> &mut Self::Target {
        &mut self.0
    }
}

fn wait_for_socket(p: &Path, child: &mut std::process::Child) {
    let t0 = Instant::now();
    while UnixStream::connect(p).is_err() {
        if let Some(s) = child.try_wait().unwrap() {
            panic!("pptofd exited early: {s}");
        }
        assert!(t0.elapsed() < T, "no socket");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn signal(child: &std::process::Child, sig: &str) {
    let ok = std::process::Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
}

mod calibrate;
mod config;
mod depth;
mod faults;
mod install;
mod interrupt;
mod outputs;
mod process;
mod recording;
mod royale;
mod socket;
