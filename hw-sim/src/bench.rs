//! The simulated bench: one world and the three simulated instruments, coupled as on the
//! lab table. The delayer's delay decides the board's reference delay; the threshold
//! generator's output decides whether the board sees a reference at all. Serial
//! instruments sit behind pseudo-terminals reached through stable symlinks in `dir`
//! (`pptof-psd`, `pptof-gpib`), as udev names them on a real bench.

use crate::instruments::pmd_board::SimBoard;
use crate::instruments::prologix::PrologixSim;
use crate::instruments::psd::PsdSim;
use crate::world::World;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// GPIB address of the simulated threshold generator.
pub const GENERATOR_ADDR: u8 = 10;
/// Baud rate of the simulated serial lines.
pub const BAUD: u32 = 115_200;

/// A running simulated bench.
pub struct SimBench {
    pub world: Arc<World>,
    pub psd: PsdSim,
    pub gpib: PrologixSim,
    pub board: Arc<Mutex<SimBoard>>,
    dir: PathBuf,
}

impl SimBench {
    /// Start the instruments for `world`, with their device links in `dir`.
    pub fn start(world: World, dir: &Path, seed: u64) -> std::io::Result<SimBench> {
        let world = Arc::new(world);
        let psd = PsdSim::spawn(&dir.join("pptof-psd"), BAUD)?;
        let gpib = PrologixSim::spawn(&dir.join("pptof-gpib"), GENERATOR_ADDR)?;
        let mut board = SimBoard::new(world.clone(), psd.delay_cell(), seed);
        board.set_reference_gate(Arc::new(gpib.reference_ok(GENERATOR_ADDR)));
        Ok(SimBench {
            world,
            psd,
            gpib,
            board: Arc::new(Mutex::new(board)),
            dir: dir.to_owned(),
        })
    }

    /// The delayer's device path.
    pub fn psd_path(&self) -> PathBuf {
        self.dir.join("pptof-psd")
    }

    /// The GPIB controller's device path.
    pub fn gpib_path(&self) -> PathBuf {
        self.dir.join("pptof-gpib")
    }
}
