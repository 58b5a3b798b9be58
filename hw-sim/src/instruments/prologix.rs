//! A simulated Prologix GPIB-USB controller on a pseudo-terminal, with an HP 8112A-style
//! generator on its bus (docs/hardware.md, docs/gpib-protocol.md).
//!
//! Host lines end in CR or LF. A line starting with an unescaped `++` is a controller
//! command; anything else is data for the instrument at the current address, with ESC
//! removed before an escaped CR, LF, ESC or `+`. `++read eoi` (or `++read`) makes the
//! controller read the addressed instrument's pending reply and pass it to the host; an
//! instrument that is not there leaves the host waiting (its read times out). Faults:
//! dropped or garbled replies and unplugging, as for the delayer.

use super::hp8112a::Hp8112aState;
use super::pty::{relink, take_fault, PtyPair};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// ASCII escape, which quotes CR, LF, ESC and `+` in data.
pub const ESC: u8 = 27;
/// Thresholds of the PMD board's 1.8 V reference input (our choice: CMOS-style 70 % / 30 %).
pub const REFERENCE_MIN_HIGH_V: f64 = 1.26;
pub const REFERENCE_MAX_LOW_V: f64 = 0.54;

/// What `++ver` answers.
pub const VERSION: &str = "Prologix GPIB-USB Controller version 6.107";

/// The controller's configuration and the instruments on its bus.
#[derive(Debug, Clone)]
pub struct Bus {
    pub mode: u8,
    pub auto: bool,
    pub eos: u8,
    pub eoi: bool,
    pub eot_enable: bool,
    pub read_tmo_ms: u32,
    pub addr: u8,
    /// How many `++addr N` commands the host sent (to check it sends them only on change).
    pub addr_commands: u32,
    /// Every data message each instrument received, in order.
    pub received: BTreeMap<u8, Vec<String>>,
    /// The generators on the bus, by primary address.
    pub generators: BTreeMap<u8, Hp8112aState>,
    /// Replies waiting to be read, per address.
    pending: BTreeMap<u8, String>,
}

impl Bus {
    /// A bus with one generator at `addr`.
    pub fn with_generator(addr: u8) -> Bus {
        Bus {
            mode: 0,
            auto: true,
            eos: 0,
            eoi: true,
            eot_enable: false,
            read_tmo_ms: 500,
            addr: 0,
            addr_commands: 0,
            received: BTreeMap::new(),
            generators: [(addr, Hp8112aState::default())].into_iter().collect(),
            pending: BTreeMap::new(),
        }
    }

    /// Handle one host line (escapes already removed for data); bytes for the host.
    pub fn line(&mut self, raw: &[u8], escaped_plus: bool) -> Option<String> {
        let text = String::from_utf8_lossy(raw).trim().to_string();
        if !escaped_plus {
            if let Some(cmd) = text.strip_prefix("++") {
                return self.controller(cmd.trim());
            }
        }
        if text.is_empty() {
            return None;
        }
        self.received
            .entry(self.addr)
            .or_default()
            .push(text.clone());
        if let Some(g) = self.generators.get_mut(&self.addr) {
            if let Some(reply) = g.message(&text) {
                self.pending.insert(self.addr, reply + "\r\n");
            }
        }
        None
    }

    fn controller(&mut self, cmd: &str) -> Option<String> {
        let mut it = cmd.split_whitespace();
        let name = it.next().unwrap_or("");
        let arg = it.next();
        let num = arg.and_then(|a| a.parse::<u32>().ok());
        match (name, num) {
            ("addr", Some(n)) if n <= 30 => {
                self.addr = n as u8;
                self.addr_commands += 1;
                None
            }
            ("addr", None) => Some(format!("{}\r\n", self.addr)),
            ("mode", Some(n)) if n <= 1 => {
                self.mode = n as u8;
                None
            }
            ("auto", Some(n)) if n <= 1 => {
                self.auto = n == 1;
                None
            }
            ("eos", Some(n)) if n <= 3 => {
                self.eos = n as u8;
                None
            }
            ("eoi", Some(n)) if n <= 1 => {
                self.eoi = n == 1;
                None
            }
            ("eot_enable", Some(n)) if n <= 1 => {
                self.eot_enable = n == 1;
                None
            }
            ("read_tmo_ms", Some(n)) if (1..=3000).contains(&n) => {
                self.read_tmo_ms = n;
                None
            }
            ("read", _) => self.pending.remove(&self.addr),
            ("ver", None) => Some(format!("{VERSION}\r\n")),
            ("clr" | "ifc" | "loc" | "llo" | "trg" | "rst" | "savecfg", _) => None,
            ("spoll", _) => Some(
                if self.pending.contains_key(&self.addr) {
                    "16\r\n"
                } else {
                    "0\r\n"
                }
                .into(),
            ),
            _ => None, // the controller ignores what it does not understand
        }
    }
}

/// Faults for the controller.
#[derive(Debug, Default)]
pub struct GpibFaults {
    pub drop_replies: AtomicU32,
    pub garble_replies: AtomicU32,
}

/// Handle on a running simulated controller.
pub struct PrologixSim {
    link: PathBuf,
    bus: Arc<Mutex<Bus>>,
    faults: Arc<GpibFaults>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    /// Time each instrument message takes to take effect (the 8112A takes 4-185 ms).
    pub latency: Duration,
}

impl PrologixSim {
    /// Start a controller reachable at `link`, with a generator at `addr`.
    pub fn spawn(link: &Path, addr: u8) -> std::io::Result<PrologixSim> {
        let mut sim = PrologixSim {
            link: link.to_owned(),
            bus: Arc::new(Mutex::new(Bus::with_generator(addr))),
            faults: Arc::new(GpibFaults::default()),
            stop: Arc::new(AtomicBool::new(false)),
            thread: None,
            latency: Duration::from_millis(4),
        };
        sim.plug()?;
        Ok(sim)
    }

    pub fn path(&self) -> &Path {
        &self.link
    }

    pub fn faults(&self) -> &GpibFaults {
        &self.faults
    }

    /// Look at or change the bus.
    pub fn with_bus<R>(&self, f: impl FnOnce(&mut Bus) -> R) -> R {
        f(&mut self.bus.lock().expect("bus"))
    }

    /// Whether the generator at `addr` outputs what the PMD board's external reference
    /// input needs: output on, a high level of at least [`REFERENCE_MIN_HIGH_V`] and a low
    /// level below [`REFERENCE_MAX_LOW_V`]. For coupling to the simulated board.
    pub fn reference_ok(&self, addr: u8) -> impl Fn() -> bool + Send + Sync + 'static {
        let bus = self.bus.clone();
        move || {
            let b = bus.lock().expect("bus");
            b.generators.get(&addr).is_some_and(|g| {
                !g.output_disabled
                    && g.values["HIL"] >= REFERENCE_MIN_HIGH_V
                    && g.values["LOL"] <= REFERENCE_MAX_LOW_V
            })
        }
    }

    pub fn unplug(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let _ = std::fs::remove_file(&self.link);
    }

    pub fn plug(&mut self) -> std::io::Result<()> {
        if self.thread.is_some() {
            return Ok(());
        }
        let pair = PtyPair::open()?;
        relink(&self.link, &pair.slave_path)?;
        self.stop.store(false, Ordering::SeqCst);
        let (bus, faults, stop, latency) = (
            self.bus.clone(),
            self.faults.clone(),
            self.stop.clone(),
            self.latency,
        );
        self.thread = Some(
            std::thread::Builder::new()
                .name("sim-prologix".into())
                .spawn(move || serve(pair, bus, faults, stop, latency))?,
        );
        Ok(())
    }
}

impl Drop for PrologixSim {
    fn drop(&mut self) {
        self.unplug();
    }
}

fn serve(
    mut pair: PtyPair,
    bus: Arc<Mutex<Bus>>,
    faults: Arc<GpibFaults>,
    stop: Arc<AtomicBool>,
    latency: Duration,
) {
    let mut line = Vec::new();
    let mut escaped = false;
    let mut first_escaped_plus = false;
    let mut buf = [0u8; 256];
    while !stop.load(Ordering::SeqCst) {
        let Some(n) = pair.read_some(&mut buf, 20) else {
            continue;
        };
        for &b in &buf[..n] {
            if escaped {
                if line.is_empty() && b == b'+' {
                    first_escaped_plus = true;
                }
                line.push(b);
                escaped = false;
            } else if b == ESC {
                escaped = true;
            } else if b == b'\r' || b == b'\n' {
                if line.is_empty() {
                    continue;
                }
                let is_data = !line.starts_with(b"++") || first_escaped_plus;
                let reply = bus.lock().expect("bus").line(&line, first_escaped_plus);
                line.clear();
                first_escaped_plus = false;
                if is_data {
                    std::thread::sleep(latency);
                }
                if let Some(r) = reply {
                    if take_fault(&faults.drop_replies) {
                        continue;
                    }
                    let mut bytes = r.into_bytes();
                    if take_fault(&faults.garble_replies) {
                        let k = bytes.len() / 2;
                        bytes[k] ^= 0x21;
                    }
                    let _ = pair.master.write_all(&bytes);
                }
            } else {
                line.push(b);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn controller_commands_and_data_routing() {
        let mut bus = Bus::with_generator(10);
        assert_eq!(
            bus.line(b"++ver", false).as_deref(),
            Some("Prologix GPIB-USB Controller version 6.107\r\n")
        );
        assert_eq!(bus.line(b"++addr 10", false), None);
        assert_eq!(bus.line(b"++addr", false).as_deref(), Some("10\r\n"));
        assert_eq!(bus.line(b"HIL 1.8 V", false), None);
        assert_eq!(bus.line(b"IHIL", false), None);
        assert_eq!(
            bus.line(b"++read eoi", false).as_deref(),
            Some(" HIL +1.80 V\r\n")
        );
        assert_eq!(bus.line(b"++read eoi", false), None, "nothing pending");
        // An escaped leading "+" is data, not a controller command.
        assert_eq!(bus.line(b"++ver", true), None);
        assert_eq!(bus.received[&10].last().unwrap(), "++ver");
        bus.line(b"++addr 5", false);
        bus.line(b"IHIL", false);
        assert_eq!(bus.line(b"++read eoi", false), None, "no instrument at 5");
    }
}
