//! The simulated PMD IRS2877C evaluation board, behind its USB operations (vendor control
//! requests and bulk reads), producing frames in the wire format of
//! docs/pmd-usb-protocol.md. This encoder is written from that text, independently of the
//! driver's decoder; tests check that the two agree.
//!
//! Frames are rendered by the forward model ([`crate::world::World`]) at the delay the
//! delayer held when the exposure started (a shared line with its changes,
//! [`super::psd::DelayLine`]), so a driver that captures before the delayer acknowledged a
//! new delay gets the old delay's frame.
//!
//! **The board's clock.** The board free-runs: exposure n starts one frame period (200 ms
//! at 5 fps) after exposure n - 1, and the frame header carries that start in µs. Time
//! the host spends between two reads passes on the board's clock too (it is real time
//! since the last frame was made), so a delayer that answers late sees the next exposure
//! begin before its change, as on a bench. What the host does not wait for is skipped:
//! by default a frame whose exposure lies in the future is made at once and the clock
//! jumps to its end (a 16-delay sweep takes the time to render it, not 3.2 s);
//! [`SimBoard::set_realtime`] makes the board wait for it instead, paced to its frame
//! rate. Frames the host has not read yet are kept (none is lost).
//!
//! **Scenes that move** (`velocity_m_per_s`) are rendered where their objects are at the
//! middle of each exposure on the board's clock, whose zero is when they stand where the
//! scene file puts them.

use super::psd::DelayLine;
use crate::pixel::Sensor;
use crate::world::{Renderer, World};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Errors of the simulated USB operations, as libusb reports them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimUsbError {
    Timeout,
    NoDevice,
    Pipe,
    InvalidParam,
}

/// Faults to inject.
#[derive(Debug, Default, Clone)]
pub struct BoardFaults {
    /// Bulk reads that time out before data flows again.
    pub stalled_reads: u32,
    /// Corrupt the payload of the next frame.
    pub corrupt_next_frame: bool,
    /// Corrupt the header of the next frame.
    pub corrupt_next_header: bool,
    /// Stamp every frame with exposure start 0 (a board whose clock does not run).
    pub frozen_clock: bool,
    /// Panic while rendering the next frame: the caller's thread unwinds in the middle of a
    /// bulk read (how a test kills the thread that reads the board).
    pub panic_next_frame: bool,
}

/// Whether the external reference input sees a usable 0 / 1.8 V square wave: set by the
/// simulated bench from the threshold generator's state (output on, levels right).
pub type ReferenceGate = Arc<dyn Fn() -> bool + Send + Sync>;

/// Largest bulk transfer the board completes at once, bytes.
pub const MAX_TRANSFER: usize = 16 * 1024;

/// The simulated board.
pub struct SimBoard {
    world: Arc<World>,
    renderer: Renderer,
    delay: Arc<DelayLine>,
    regs: BTreeMap<u16, u16>,
    streaming: bool,
    plugged: bool,
    sequence: u32,
    /// The board's clock at host instant `at`, µs.
    clock_us: u64,
    at: Instant,
    /// The next exposure's start, board µs.
    next_start_us: u64,
    realtime: bool,
    out: Vec<u8>,
    sent: usize,
    seed: u64,
    pub faults: BoardFaults,
    a: Vec<f64>,
    b: Vec<f64>,
    gate: Option<ReferenceGate>,
}

const REG_EXPOSURE_US: u16 = 0xA000;
const REG_FRAME_RATE: u16 = 0xA001;
const REG_MODULATION: u16 = 0xA002;
const REG_CHIP_ID: u16 = 0xA0FF;

impl SimBoard {
    /// A board looking at `world`, its reference delayed by the delay on `delay`.
    pub fn new(world: Arc<World>, delay: Arc<DelayLine>, seed: u64) -> SimBoard {
        let renderer = world.renderer(0.0, 50e-9);
        let n = world.pixels.width * world.pixels.height;
        let regs = [
            (
                REG_EXPOSURE_US,
                (world.sensor.exposure_s * 1e6).round().min(65_535.0) as u16,
            ),
            (REG_FRAME_RATE, 500),
            (REG_MODULATION, 0),
            (REG_CHIP_ID, 0x2877),
        ]
        .into_iter()
        .collect();
        SimBoard {
            world,
            renderer,
            delay,
            regs,
            streaming: false,
            plugged: true,
            sequence: 0,
            clock_us: 0,
            at: Instant::now(),
            next_start_us: 0,
            realtime: false,
            out: Vec::new(),
            sent: 0,
            seed,
            faults: BoardFaults::default(),
            a: vec![0.0; n],
            b: vec![0.0; n],
            gate: None,
        }
    }

    /// Pace frames to the frame rate in real time (each read waits for its exposure to
    /// end) instead of making a future frame at once.
    pub fn set_realtime(&mut self, on: bool) {
        self.realtime = on;
    }

    /// The board's clock now, µs.
    fn clock_now(&self, now: Instant) -> u64 {
        self.clock_us + now.saturating_duration_since(self.at).as_micros() as u64
    }

    /// The host instant of board time `t` (µs), by the current pairing.
    fn host_instant(&self, t: u64) -> Instant {
        if t >= self.clock_us {
            self.at + Duration::from_micros(t - self.clock_us)
        } else {
            self.at
                .checked_sub(Duration::from_micros(self.clock_us - t))
                .unwrap_or(self.at)
        }
    }

    /// Couple the external reference input to a threshold generator: frames are rendered
    /// with the reference only while `gate` says it is there.
    pub fn set_reference_gate(&mut self, gate: ReferenceGate) {
        self.gate = Some(gate);
    }

    /// Pull the cable: every operation fails until [`SimBoard::replug`]; streaming stops.
    pub fn unplug(&mut self) {
        self.plugged = false;
        self.streaming = false;
        self.out.clear();
        self.sent = 0;
    }

    /// Plug it back: the board powers up with its default registers kept, not streaming.
    pub fn replug(&mut self) {
        self.plugged = true;
    }

    /// Frames produced so far.
    pub fn frames_sent(&self) -> u32 {
        self.sequence
    }

    fn alive(&self) -> Result<(), SimUsbError> {
        if self.plugged {
            Ok(())
        } else {
            Err(SimUsbError::NoDevice)
        }
    }

    /// A vendor control request with data from the board.
    pub fn control_in(
        &mut self,
        request: u8,
        value: u16,
        _index: u16,
        buf: &mut [u8],
    ) -> Result<usize, SimUsbError> {
        self.alive()?;
        match request {
            0x01 => {
                let v = *self.regs.get(&value).ok_or(SimUsbError::Pipe)?;
                let bytes = v.to_be_bytes();
                let n = buf.len().min(2);
                buf[..n].copy_from_slice(&bytes[..n]);
                Ok(n)
            }
            0x10 => {
                let (w, h) = (
                    self.world.pixels.width as u16,
                    self.world.pixels.height as u16,
                );
                let mut info = vec![1u8];
                info.extend_from_slice(&0x0102u16.to_le_bytes());
                info.extend_from_slice(&w.to_le_bytes());
                info.extend_from_slice(&h.to_le_bytes());
                let n = buf.len().min(info.len());
                buf[..n].copy_from_slice(&info[..n]);
                Ok(n)
            }
            _ => Err(SimUsbError::Pipe),
        }
    }

    /// A vendor control request with data to the board.
    pub fn control_out(
        &mut self,
        request: u8,
        value: u16,
        _index: u16,
        data: &[u8],
    ) -> Result<usize, SimUsbError> {
        self.alive()?;
        match request {
            0x02 => {
                if data.len() != 2 || value == REG_CHIP_ID || !self.regs.contains_key(&value) {
                    return Err(SimUsbError::Pipe);
                }
                let v = u16::from_be_bytes([data[0], data[1]]);
                let ok = match value {
                    REG_EXPOSURE_US => (1..=50_000).contains(&v),
                    REG_FRAME_RATE => (10..=6_000).contains(&v),
                    REG_MODULATION => v <= 1,
                    _ => true,
                };
                if !ok {
                    return Err(SimUsbError::Pipe);
                }
                self.regs.insert(value, v);
                Ok(2)
            }
            0x11 => {
                if !self.streaming {
                    // The first exposure begins now.
                    let now = Instant::now();
                    self.clock_us = self.clock_now(now);
                    self.at = now;
                    self.next_start_us = self.clock_us;
                }
                self.streaming = true;
                Ok(0)
            }
            0x12 => {
                self.streaming = false;
                self.out.clear();
                self.sent = 0;
                Ok(0)
            }
            _ => Err(SimUsbError::Pipe),
        }
    }

    /// A bulk read from endpoint 0x81: the next bytes of the frame stream.
    pub fn bulk_in(&mut self, endpoint: u8, buf: &mut [u8]) -> Result<usize, SimUsbError> {
        self.alive()?;
        if endpoint != 0x81 {
            return Err(SimUsbError::InvalidParam);
        }
        if !self.streaming {
            return Err(SimUsbError::Timeout);
        }
        if self.faults.stalled_reads > 0 {
            self.faults.stalled_reads -= 1;
            return Err(SimUsbError::Timeout);
        }
        if self.sent == self.out.len() {
            self.render_frame();
        }
        let n = buf.len().min(MAX_TRANSFER).min(self.out.len() - self.sent);
        buf[..n].copy_from_slice(&self.out[self.sent..self.sent + n]);
        self.sent += n;
        Ok(n)
    }

    /// Render the next frame at the delay in effect now and encode it.
    fn render_frame(&mut self) {
        if std::mem::take(&mut self.faults.panic_next_frame) {
            panic!("injected fault: the simulated board panicked while rendering a frame");
        }
        let exposure_us = self.regs[&REG_EXPOSURE_US] as u32;
        let period_us = (100_000_000 / self.regs[&REG_FRAME_RATE] as u64).max(exposure_us as u64);
        let external = self.regs[&REG_MODULATION] == 1;
        let reference_present = self.gate.as_ref().is_none_or(|g| g());
        let start = self.next_start_us;
        let end = start + exposure_us as u64;
        let mut now = Instant::now();
        let began = self.host_instant(start);
        let delay_ps = if began <= now {
            self.delay.at(began)
        } else {
            self.delay.get()
        };
        if self.realtime {
            let done = self.host_instant(end);
            if done > now {
                std::thread::sleep(done - now);
                now = Instant::now();
            }
        }
        self.clock_us = self.clock_now(now).max(end);
        self.at = now;
        self.next_start_us = start + period_us;
        let s = delay_ps as f64 * 1e-12;
        // Light scales with the exposure set on the board.
        let sensor = Sensor {
            exposure_s: exposure_us as f64 * 1e-6,
            ..self.world.sensor.clone()
        };
        let frame_seed = self.seed ^ (self.sequence as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        // A moving scene where its objects are at the middle of this exposure, on the
        // board's clock (its epoch, when they are where the file puts them, is the clock's
        // zero); its surfaces' delays tabulated with 2 ns to spare, again when they leave.
        let moved = self.world.moving().then(|| {
            let p = self
                .world
                .pixels_at((start as f64 + exposure_us as f64 / 2.0) * 1e-6);
            if !self.renderer.covers(&p) {
                self.renderer = self.world.renderer_for(&p, 0.0, 50e-9, 2e-9);
            }
            p
        });
        let pixels = moved.as_ref().unwrap_or(&self.world.pixels);
        if external && reference_present {
            self.world.render_taps_from(
                pixels,
                &self.renderer,
                s,
                &sensor,
                frame_seed,
                (&mut self.a, &mut self.b),
            );
        } else {
            // Without the external reference (internal mode, or no square wave at the
            // input) the pixels demodulate nothing from the lamp: both taps see half the
            // light.
            let ideal_c = Renderer {
                table: crate::correlation::CorrelationTable {
                    x0: 0.0,
                    h: 1.0,
                    values: vec![0.0, 0.0],
                },
                duty: 0.5,
                covers: (f64::NEG_INFINITY, f64::INFINITY),
            };
            self.world.render_taps_from(
                pixels,
                &ideal_c,
                s,
                &sensor,
                frame_seed,
                (&mut self.a, &mut self.b),
            );
        }
        let w = self.world.pixels.width;
        let h = self.world.pixels.height;
        let tap = |v: &[f64]| {
            v.iter()
                .map(|&x| x.clamp(0.0, 4095.0) as u16)
                .collect::<Vec<u16>>()
        };
        let (ta, tb) = (tap(&self.a), tap(&self.b));
        // The metadata row is one row wide: a frame narrower than its five words carries
        // the ones that fit.
        let mut meta = vec![0u16; w];
        let words = [
            self.sequence as u16,
            (self.sequence >> 16) as u16,
            exposure_us as u16,
            (exposure_us >> 16) as u16,
            5500, // sensor temperature, 0.01 deg C
        ];
        for (m, v) in meta.iter_mut().zip(words) {
            *m = v;
        }
        self.out = encode_frame(
            self.sequence,
            if self.faults.frozen_clock { 0 } else { start },
            external,
            w,
            h,
            exposure_us,
            &ta,
            &tb,
            &meta,
        );
        if std::mem::take(&mut self.faults.corrupt_next_frame) {
            let k = 40 + self.out.len() / 3;
            self.out[k] ^= 0xFF;
        }
        if std::mem::take(&mut self.faults.corrupt_next_header) {
            self.out[10] ^= 0x01;
        }
        self.sent = 0;
        self.sequence = self.sequence.wrapping_add(1);
    }
}

/// CRC-32 (IEEE 802.3, reflected polynomial 0xEDB88320), bitwise.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in bytes {
        crc ^= b as u32;
        for _ in 0..8 {
            let mask = (crc & 1).wrapping_neg();
            crc = (crc >> 1) ^ (0xEDB8_8320 & mask);
        }
    }
    !crc
}

/// Encode one frame per docs/pmd-usb-protocol.md.
#[allow(clippy::too_many_arguments)]
pub fn encode_frame(
    sequence: u32,
    timestamp_us: u64,
    external: bool,
    w: usize,
    h: usize,
    exposure_us: u32,
    a: &[u16],
    b: &[u16],
    meta: &[u16],
) -> Vec<u8> {
    let mut payload = Vec::new();
    for plane in [a, b] {
        let mut i = 0;
        while i < plane.len() {
            let p0 = plane[i] & 0xFFF;
            let p1 = if i + 1 < plane.len() {
                plane[i + 1] & 0xFFF
            } else {
                0
            };
            payload.push((p0 & 0xFF) as u8);
            payload.push(((p0 >> 8) | ((p1 & 0xF) << 4)) as u8);
            payload.push((p1 >> 4) as u8);
            i += 2;
        }
    }
    for &m in meta {
        payload.push((m & 0xFF) as u8);
        payload.push((m >> 8) as u8);
    }
    let mut out = Vec::with_capacity(44 + payload.len());
    out.extend_from_slice(b"PMDF");
    out.push(1);
    out.push(external as u8);
    out.extend_from_slice(&40u16.to_le_bytes());
    out.extend_from_slice(&sequence.to_le_bytes());
    out.extend_from_slice(&timestamp_us.to_le_bytes());
    out.extend_from_slice(&(w as u16).to_le_bytes());
    out.extend_from_slice(&(h as u16).to_le_bytes());
    out.extend_from_slice(&exposure_us.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    out.extend_from_slice(&[0; 4]);
    let c = crc32(&out);
    out.extend_from_slice(&c.to_le_bytes());
    let pc = crc32(&payload);
    out.extend(payload);
    out.extend_from_slice(&pc.to_le_bytes());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_check_value() {
        // The standard check value of CRC-32/ISO-HDLC.
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }
}
