//! pptofd end to end on the simulated bench, in process and as a process, one file per
//! subject: depth against the ground truth (depth), injected faults (faults), the socket
//! under abuse and load (socket), the process under systemd and its client commands
//! (process), what the client tools write (outputs), recordings (recording), config files
//! (config), and what a lab PC installs (install). One test crate,
//! so the daemon and its bench are linked once.

use pptof::daemon::config::Config;
use pptof::daemon::notify::Notifier;
use pptof::daemon::{Handle, Options};
use pptof::depth::Validity;
use pptof_client::{Client, ClientError};
use pptof_protocol::status::Status;
use pptof_protocol::wire::{self, Command, Kind};
use std::io::{Read, Write};
use std::os::unix::net::{UnixDatagram, UnixStream};
use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use crate::bench;
use crate::common::run;
use bench::{bench_files, spawn, spawn_file, truth, try_spawn_file, LIFIMAX};

/// A fault injected into the simulated bench.
type Inject = Box<dyn Fn(&hw_sim::bench::SimBench)>;

const ALL: [&str; 5] = ["depth", "path", "amplitude", "validity", "crlb"];
const T: Duration = Duration::from_secs(20);

/// The status once `pred` holds, or a panic with the last status after `T`.
fn wait_status(
    c: &mut Client,
    what: &str,
    pred: impl Fn(&pptof_protocol::status::Status) -> bool,
) -> pptof_protocol::status::Status {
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

/// A frame's pixels against the world's truth: lit pixels and how many are valid, unlit
/// ones valid, and the valid ones on a surface within 3 CRLB of the true path less
/// `offset` (m: a calibrated curve's d_o differs from the scene's), with their errors.
#[derive(Debug, Default)]
struct Tally {
    lit: usize,
    lit_valid: usize,
    unlit_valid: usize,
    judged: usize,
    within: usize,
    errors: Vec<f64>,
}

impl Tally {
    fn add(&mut self, world: &hw_sim::world::World, f: &pptof_client::Frame, offset: f64) {
        let path = f.f32s("path").unwrap().unwrap();
        let crlb = f.f32s("crlb").unwrap().unwrap();
        let v = f.validity().unwrap().unwrap();
        for i in 0..path.len() {
            let valid = v[i] == Validity::Valid as u8;
            let is_lit = world.pixels.signal_e[i] > 0.0;
            self.lit += is_lit as usize;
            self.lit_valid += (is_lit && valid) as usize;
            self.unlit_valid += (!is_lit && valid) as usize;
            if valid && world.pixels.hit[i] {
                self.judged += 1;
                let e = (path[i] as f64 - offset - world.pixels.truth_path_m[i]).abs();
                self.errors.push(e);
                self.within += (e <= 3.0 * crlb[i] as f64) as usize;
            }
        }
    }

    /// No unlit pixel valid, at least 98 % of lit ones valid, at least 97 % of the judged
    /// within 3 CRLB.
    fn assert_holds(&self) {
        assert_eq!(self.unlit_valid, 0);
        assert!(
            self.lit_valid as f64 >= 0.98 * self.lit as f64,
            "{} of {} lit valid",
            self.lit_valid,
            self.lit
        );
        assert!(
            self.within as f64 >= 0.97 * self.judged as f64,
            "{} of {} within 3 CRLB",
            self.within,
            self.judged
        );
    }
}

/// `pptof ARGS` against the daemon at `socket` (`$PPTOF_SOCKET`), which must succeed; its
/// stdout.
fn pptof_at(socket: &Path, args: &[&str]) -> Vec<u8> {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_pptof"))
        .args(args)
        .env("PPTOF_SOCKET", socket)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    o.stdout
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
mod rolling;
mod royale;
mod socket;
