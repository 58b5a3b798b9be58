//! The simulated MPD picosecond delayer (PSD), answering the same bytes as the unit.
//!
//! Protocol (docs/hardware.md and docs/psd-protocol.md): commands end in `#`
//! (a trailing CR/LF is ignored); in echo mode (on at power-up) the reply is
//! `<command>#<value>#`, otherwise `<value>#`; errors are `ERR<n>#` in place of the value.
//! Our choices where the manual is silent: replies end in CR LF; a delay off the 10 ps grid
//! is truncated to it and the held value echoed; the unit takes [`PsdSim::latency`] per
//! command and sends its reply at the line's byte time.
//!
//! Faults are set per test through [`Faults`]: dropped, garbled or late replies, injected
//! `ERR` codes, local mode, and unplugging.

use super::pty::{relink, take_fault, PtyPair};
use std::collections::VecDeque;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The unit's programmable range, ps.
pub const MAX_DELAY_PS: u32 = 50_000;
/// The unit's step, ps.
pub const STEP_PS: u32 = 10;

/// What the simulated unit holds.
#[derive(Debug, Clone, PartialEq)]
pub struct PsdState {
    pub delay_ps: u32,
    pub max_delay_ps: u32,
    pub width_ns: u32,
    pub trigger_mv: i32,
    pub divider: u32,
    pub rising_edge: bool,
    pub output_enabled: bool,
    pub echo: bool,
    pub high_speed: bool,
    /// Front-panel (local) mode: set commands are refused with ERR2.
    pub local: bool,
    pub temperature_c: f64,
}

impl Default for PsdState {
    fn default() -> Self {
        PsdState {
            delay_ps: 0,
            max_delay_ps: MAX_DELAY_PS,
            width_ns: 20,
            trigger_mv: 0,
            divider: 1,
            rising_edge: true,
            output_enabled: true,
            echo: true,
            high_speed: false,
            local: false,
            temperature_c: 55.0,
        }
    }
}

/// Faults to inject, set by a test while the simulator runs.
#[derive(Debug, Default)]
pub struct Faults {
    /// Replies to swallow (the unit answers nothing).
    pub drop_replies: AtomicU32,
    /// Replies to corrupt (one byte flipped).
    pub garble_replies: AtomicU32,
    /// Extra delay before the next replies, ms.
    pub late_ms: AtomicU32,
    /// Extra time the unit takes over the next command only, ms: it applies the command
    /// (a new delay takes effect) and replies that much later (the unit busy once).
    pub late_once_ms: AtomicU32,
    /// If non-zero, the next command is answered with this error code.
    pub error_code: AtomicU32,
}

/// The delay the unit holds and when it changed, shared with the simulated board, which
/// renders each frame at the delay in effect when its exposure began (an exposure that
/// began before a change keeps the old delay, however late it is read).
#[derive(Debug)]
pub struct DelayLine {
    changes: Mutex<Changes>,
}

#[derive(Debug)]
struct Changes {
    /// The delay before the oldest change kept, ps.
    before: u32,
    /// The last changes: when, and the delay from then on (ps), oldest first.
    log: VecDeque<(Instant, u32)>,
}

/// Changes a [`DelayLine`] remembers: the board asks about the last few frame periods.
const CHANGES_KEPT: usize = 64;

impl DelayLine {
    pub fn new(ps: u32) -> DelayLine {
        DelayLine {
            changes: Mutex::new(Changes {
                before: ps,
                log: VecDeque::new(),
            }),
        }
    }

    /// The delay now, ps.
    pub fn get(&self) -> u32 {
        let c = self.changes.lock().expect("delay line");
        c.log.back().map_or(c.before, |&(_, v)| v)
    }

    /// Hold `ps` from now on.
    pub fn set(&self, ps: u32) {
        let mut c = self.changes.lock().expect("delay line");
        if c.log.back().map_or(c.before, |&(_, v)| v) == ps {
            return;
        }
        if c.log.len() == CHANGES_KEPT {
            if let Some((_, v)) = c.log.pop_front() {
                c.before = v;
            }
        }
        c.log.push_back((Instant::now(), ps));
    }

    /// The delay in effect at `t`, ps.
    pub fn at(&self, t: Instant) -> u32 {
        let c = self.changes.lock().expect("delay line");
        c.log
            .iter()
            .rev()
            .find(|&&(when, _)| when <= t)
            .map_or(c.before, |&(_, v)| v)
    }
}

/// Handle on a running simulated delayer.
pub struct PsdSim {
    link: PathBuf,
    state: Arc<Mutex<PsdState>>,
    /// The delay in effect, shared with the simulated bench.
    delay: Arc<DelayLine>,
    faults: Arc<Faults>,
    stop: Arc<AtomicBool>,
    plugged: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    /// Time the unit takes per command.
    pub latency: Duration,
    baud: u32,
}

impl PsdSim {
    /// Start a simulated delayer reachable at `link` (a symlink the simulator maintains).
    pub fn spawn(link: &Path, baud: u32) -> std::io::Result<PsdSim> {
        let mut sim = PsdSim {
            link: link.to_owned(),
            state: Arc::new(Mutex::new(PsdState::default())),
            delay: Arc::new(DelayLine::new(0)),
            faults: Arc::new(Faults::default()),
            stop: Arc::new(AtomicBool::new(false)),
            plugged: Arc::new(AtomicBool::new(false)),
            thread: None,
            latency: Duration::from_millis(1),
            baud,
        };
        sim.plug()?;
        Ok(sim)
    }

    /// The path drivers open.
    pub fn path(&self) -> &Path {
        &self.link
    }

    /// The faults to inject.
    pub fn faults(&self) -> &Faults {
        &self.faults
    }

    /// The delay the unit holds now, ps (what the simulated bench's reference sees).
    pub fn delay_ps(&self) -> u32 {
        self.delay.get()
    }

    /// The shared line holding the delay in effect, for coupling to a simulated bench.
    pub fn delay_cell(&self) -> Arc<DelayLine> {
        self.delay.clone()
    }

    /// Change the unit's state (e.g. put it in local mode).
    pub fn with_state<R>(&self, f: impl FnOnce(&mut PsdState) -> R) -> R {
        f(&mut self.state.lock().expect("state"))
    }

    /// Pull the USB cable: both ends of the line close.
    pub fn unplug(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.plugged.store(false, Ordering::SeqCst);
        let _ = std::fs::remove_file(&self.link);
    }

    /// Plug it back in: a new line behind the same path. The unit keeps its state.
    pub fn plug(&mut self) -> std::io::Result<()> {
        if self.plugged.load(Ordering::SeqCst) {
            return Ok(());
        }
        let pair = PtyPair::open()?;
        relink(&self.link, &pair.slave_path)?;
        self.stop.store(false, Ordering::SeqCst);
        self.plugged.store(true, Ordering::SeqCst);
        let (state, delay, faults, stop) = (
            self.state.clone(),
            self.delay.clone(),
            self.faults.clone(),
            self.stop.clone(),
        );
        let latency = self.latency;
        let byte_time = Duration::from_secs_f64(10.0 / self.baud as f64);
        self.thread = Some(
            std::thread::Builder::new()
                .name("sim-psd".into())
                .spawn(move || serve(pair, state, delay, faults, stop, latency, byte_time))?,
        );
        Ok(())
    }
}

impl Drop for PsdSim {
    fn drop(&mut self) {
        self.unplug();
    }
}

/// The unit's loop: read commands, answer them, until stopped.
fn serve(
    mut pair: PtyPair,
    state: Arc<Mutex<PsdState>>,
    delay: Arc<DelayLine>,
    faults: Arc<Faults>,
    stop: Arc<AtomicBool>,
    latency: Duration,
    byte_time: Duration,
) {
    let mut line = Vec::new();
    let mut buf = [0u8; 256];
    while !stop.load(Ordering::SeqCst) {
        let Some(n) = pair.read_some(&mut buf, 20) else {
            continue;
        };
        for &b in &buf[..n] {
            if b == b'#' {
                let cmd = String::from_utf8_lossy(&line).trim().to_string();
                line.clear();
                let busy = faults.late_once_ms.swap(0, Ordering::SeqCst);
                if busy > 0 {
                    std::thread::sleep(Duration::from_millis(busy as u64));
                }
                let reply = {
                    let mut st = state.lock().expect("state");
                    let r = answer(&cmd, &mut st, &faults);
                    delay.set(st.delay_ps);
                    r
                };
                std::thread::sleep(
                    latency + Duration::from_millis(faults.late_ms.load(Ordering::SeqCst) as u64),
                );
                if take_fault(&faults.drop_replies) {
                    continue;
                }
                let mut bytes = reply.into_bytes();
                if take_fault(&faults.garble_replies) && !bytes.is_empty() {
                    let k = bytes.len() / 2;
                    bytes[k] ^= 0x5A;
                }
                std::thread::sleep(byte_time * bytes.len() as u32);
                let _ = pair.master.write_all(&bytes);
            } else if b != b'\r' && b != b'\n' {
                line.push(b);
                if line.len() > 64 {
                    line.clear(); // garbage: the unit resynchronises on the next '#'
                }
            }
        }
    }
}

/// The reply to one command (without its `#`), framed for the echo mode in force.
pub fn answer(cmd: &str, st: &mut PsdState, faults: &Faults) -> String {
    let forced = faults.error_code.swap(0, Ordering::SeqCst);
    let value = if forced != 0 {
        Err(forced as u8)
    } else {
        execute(cmd, st)
    };
    let value = match value {
        Ok(v) => v,
        Err(code) => format!("ERR{code}"),
    };
    // EM0 switches echo off for its own reply already.
    if st.echo {
        format!("{cmd}#{value}#\r\n")
    } else {
        format!("{value}#\r\n")
    }
}

/// Execute a command; the value to report or an error code.
fn execute(cmd: &str, st: &mut PsdState) -> Result<String, u8> {
    let num = |s: &str| s.parse::<i64>().map_err(|_| 1u8);
    let set = |st: &PsdState| if st.local { Err(2) } else { Ok(()) };
    match cmd {
        "RD" => return Ok(st.delay_ps.to_string()),
        "RMD" => return Ok(st.max_delay_ps.to_string()),
        "RP" => return Ok(st.width_ns.to_string()),
        "RH" => return Ok(st.trigger_mv.to_string()),
        "RV" => return Ok(st.divider.to_string()),
        "RE" => return Ok((st.rising_edge as u8).to_string()),
        "RO" => return Ok((st.output_enabled as u8).to_string()),
        "RT" => return Ok(format!("{:.1}", st.temperature_c)),
        _ => {}
    }
    let (op, arg) = cmd.split_at(cmd.len().min(2));
    let v = num(arg)?;
    let flag = |v: i64| match v {
        0 => Ok(false),
        1 => Ok(true),
        _ => Err(1),
    };
    match op {
        "SD" => {
            set(st)?;
            if v < 0 {
                return Err(8);
            }
            if v > st.max_delay_ps as i64 {
                return Err(7);
            }
            st.delay_ps = (v as u32 / STEP_PS) * STEP_PS;
            Ok(st.delay_ps.to_string())
        }
        "SP" => {
            set(st)?;
            match v {
                v if v > 250 => Err(9),
                v if v < 1 => Err(10),
                v => {
                    st.width_ns = v as u32;
                    Ok(v.to_string())
                }
            }
        }
        "SH" => {
            set(st)?;
            match v {
                v if v > 2000 => Err(5),
                v if v < -2000 => Err(6),
                v => {
                    st.trigger_mv = (v / 10 * 10) as i32;
                    Ok(st.trigger_mv.to_string())
                }
            }
        }
        "SV" => {
            set(st)?;
            match v {
                v if v > 999 => Err(3),
                v if v < 1 => Err(4),
                v => {
                    st.divider = v as u32;
                    Ok(v.to_string())
                }
            }
        }
        "SE" => {
            set(st)?;
            st.rising_edge = flag(v)?;
            Ok(v.to_string())
        }
        "EO" => {
            set(st)?;
            st.output_enabled = flag(v)?;
            Ok(v.to_string())
        }
        "EM" => {
            st.echo = flag(v)?;
            Ok(v.to_string())
        }
        "HS" => {
            st.high_speed = flag(v)?;
            Ok(v.to_string())
        }
        _ => Err(1),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn answers_follow_the_manual() {
        let mut st = PsdState::default();
        let f = Faults::default();
        assert_eq!(answer("SD12340", &mut st, &f), "SD12340#12340#\r\n");
        assert_eq!(st.delay_ps, 12_340);
        assert_eq!(
            answer("SD12345", &mut st, &f),
            "SD12345#12340#\r\n",
            "truncated to the grid"
        );
        assert_eq!(answer("SD60000", &mut st, &f), "SD60000#ERR7#\r\n");
        assert_eq!(answer("SD-5", &mut st, &f), "SD-5#ERR8#\r\n");
        assert_eq!(answer("RD", &mut st, &f), "RD#12340#\r\n");
        assert_eq!(answer("RMD", &mut st, &f), "RMD#50000#\r\n");
        assert_eq!(answer("XX", &mut st, &f), "XX#ERR1#\r\n");
        assert_eq!(answer("SV1000", &mut st, &f), "SV1000#ERR3#\r\n");
        assert_eq!(answer("SP0", &mut st, &f), "SP0#ERR10#\r\n");
        st.local = true;
        assert_eq!(answer("SD100", &mut st, &f), "SD100#ERR2#\r\n");
        assert_eq!(
            answer("RD", &mut st, &f),
            "RD#12340#\r\n",
            "queries work in local mode"
        );
        st.local = false;
        assert_eq!(answer("EM0", &mut st, &f), "0#\r\n");
        assert_eq!(answer("RD", &mut st, &f), "12340#\r\n");
        f.error_code.store(7, Ordering::SeqCst);
        assert_eq!(answer("RD", &mut st, &f), "ERR7#\r\n");
    }
}
