//! The memory budget of sweeps (`[daemon] memory_budget_mb`): what a sweep's raw data takes
//! in every place it can wait, a rolling sweep's window besides.

use super::Sweep;

/// The memory a sweep may take, as `[daemon] memory_budget_mb` bounds it: every sweep's raw
/// A - B and A + B (two f32 per pixel and delay) in each of the places a sweep can wait at
/// once (the acquisition filling one, the depth stage's queue, each worker's).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Budget {
    /// Pixels per frame.
    pub pixels: usize,
    /// Raw sweeps that can be held at once.
    pub in_flight: usize,
    /// Raw sweeps held besides those while a client subscribes to `raw`: the ring each raw
    /// subscriber reads from (`[daemon] client_queue`), whose sweeps cannot go back to the
    /// acquisition's pool until every raw subscriber has read them.
    pub raw_ring: usize,
    /// The budget, bytes.
    pub bytes: u64,
}

impl Budget {
    /// Bytes of raw sweeps in flight for a sweep of `delays` delays.
    pub fn sweep_bytes(&self, delays: usize) -> u64 {
        delays as u64 * self.pixels as u64 * 8 * self.in_flight as u64
    }

    /// Whether `s` fits, and if not its size against the budget in words.
    pub fn check(&self, s: &Sweep) -> Result<(), String> {
        let need = self.sweep_bytes(s.delays.len());
        if s.rolling {
            let window = crate::acquisition::Rolling::bytes(
                s.delays.len(),
                s.frames_per_delay.max(1),
                self.pixels,
            ) as u64;
            if need + window <= self.bytes {
                return Ok(());
            }
            return Err(format!(
                "sweep `{}`: rolling, a window of {} delays x {} frames x {} pixels = {} MB \
                 (9 bytes per pixel and frame, 8 per pixel and delay for its running sums) \
                 and {} sweeps in flight = {} MB; allowed: at most [daemon] memory_budget_mb \
                 = {} MB (fewer delays or frames_per_delay)",
                s.name,
                s.delays.len(),
                s.frames_per_delay.max(1),
                self.pixels,
                window.div_ceil(1 << 20),
                self.in_flight,
                need.div_ceil(1 << 20),
                self.bytes >> 20,
            ));
        }
        if need <= self.bytes {
            return Ok(());
        }
        Err(format!(
            "sweep `{}`: {} delays x {} pixels x 8 bytes x {} sweeps in flight = {} MB; allowed: \
             at most [daemon] memory_budget_mb = {} MB (at most {} delays here)",
            s.name,
            s.delays.len(),
            self.pixels,
            self.in_flight,
            need.div_ceil(1 << 20),
            self.bytes >> 20,
            self.bytes / (self.pixels as u64 * 8 * self.in_flight as u64).max(1)
        ))
    }
}

impl Budget {
    /// Whether a sweep of `delays` delays fits with raw subscribers (its sweeps in flight
    /// and the raw ring), and if not its size against the budget in words.
    pub fn check_raw(&self, name: &str, delays: usize) -> Result<(), String> {
        let held = self.in_flight + self.raw_ring;
        let per_sweep = self.pixels as u64 * 8;
        let need = delays as u64 * per_sweep * held as u64;
        if need <= self.bytes {
            return Ok(());
        }
        Err(format!(
            "sweep `{name}` with a raw subscriber: {delays} delays x {} pixels x 8 bytes x ({} \
             sweeps in flight + {} held for raw subscribers) = {} MB; allowed: at most [daemon] \
             memory_budget_mb = {} MB (at most {} delays with raw subscribers)",
            self.pixels,
            self.in_flight,
            self.raw_ring,
            need.div_ceil(1 << 20),
            self.bytes >> 20,
            self.bytes / (per_sweep * held as u64).max(1)
        ))
    }
}
