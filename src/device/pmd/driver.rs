//! The board driver: device info, registers, configuration and the frame stream, over any
//! [`UsbLink`].

use super::link::{UsbError, UsbLink};
use super::protocol::*;
use std::time::{Duration, Instant};

/// Timeout of a control transfer.
pub const CONTROL_TIMEOUT: Duration = Duration::from_millis(500);
/// Timeout of one bulk transfer.
pub const BULK_TIMEOUT: Duration = Duration::from_millis(100);
/// Bytes asked for per bulk transfer.
pub const TRANSFER_LEN: usize = 16 * 1024;

/// Errors of the board driver.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum BoardError {
    #[error("{0}")]
    Usb(#[from] UsbError),
    #[error("the board speaks wire format version {0}; this driver speaks version {VERSION}")]
    Version(u8),
    #[error("the board's chip id is {0:#06x}, not an IRS2877C ({CHIP_ID_IRS2877C:#06x})")]
    ChipId(u16),
    #[error("register {reg:#06x} reads {got} after writing {wanted}")]
    Verify { reg: u16, wanted: u16, got: u16 },
    #[error("{what} = {value} is outside {range}")]
    OutOfRange {
        what: &'static str,
        value: String,
        range: &'static str,
    },
    #[error("no frame within {0:?}")]
    NoFrame(Duration),
    /// A capture path other than the vendor protocol failed (V4L2).
    #[error("{0}")]
    Capture(String),
}

/// What the board reports about itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BoardInfo {
    pub protocol: u8,
    pub firmware: u16,
    pub width: usize,
    pub height: usize,
}

/// First wait between reconnection attempts; it doubles up to [`BACKOFF_MAX`].
pub const BACKOFF_START: Duration = Duration::from_millis(50);
pub const BACKOFF_MAX: Duration = Duration::from_secs(2);

/// Open a board through `connect` (which finds and opens the link), retrying with doubling
/// waits until `give_up` has passed. A permission error is not retried: it will not go
/// away by itself, and its message says what to do.
pub fn open_with_backoff<L: UsbLink>(
    mut connect: impl FnMut() -> Result<L, UsbError>,
    give_up: Duration,
) -> Result<PmdBoard<L>, BoardError> {
    let deadline = Instant::now() + give_up;
    let mut wait = BACKOFF_START;
    loop {
        let err = match connect().map_err(BoardError::from).and_then(PmdBoard::open) {
            Ok(b) => return Ok(b),
            Err(e @ BoardError::Usb(UsbError::Permission(_))) => return Err(e),
            Err(e) => e,
        };
        let now = Instant::now();
        if now >= deadline {
            return Err(err);
        }
        std::thread::sleep(wait.min(deadline - now));
        wait = (wait * 2).min(BACKOFF_MAX);
    }
}

/// A board behind a link.
pub struct PmdBoard<L: UsbLink> {
    link: L,
    pub info: BoardInfo,
    assembler: FrameAssembler,
    buf: Vec<u8>,
}

impl<L: UsbLink> PmdBoard<L> {
    /// Check the wire format and chip, and take the board.
    pub fn open(mut link: L) -> Result<PmdBoard<L>, BoardError> {
        let mut info = [0u8; 7];
        let n = link.control_in(REQ_INFO, 0, 0, &mut info, CONTROL_TIMEOUT)?;
        if n < 7 {
            return Err(UsbError::Other(format!("device info of {n} bytes")).into());
        }
        if info[0] != VERSION {
            return Err(BoardError::Version(info[0]));
        }
        let info = BoardInfo {
            protocol: info[0],
            firmware: u16::from_le_bytes([info[1], info[2]]),
            width: u16::from_le_bytes([info[3], info[4]]) as usize,
            height: u16::from_le_bytes([info[5], info[6]]) as usize,
        };
        let mut board = PmdBoard {
            link,
            info,
            assembler: FrameAssembler::new(),
            buf: vec![0; TRANSFER_LEN],
        };
        let chip = board.read_register(REG_CHIP_ID)?;
        if chip != CHIP_ID_IRS2877C {
            return Err(BoardError::ChipId(chip));
        }
        Ok(board)
    }

    /// Read an imager register.
    pub fn read_register(&mut self, reg: u16) -> Result<u16, BoardError> {
        let mut b = [0u8; 2];
        let n = self
            .link
            .control_in(REQ_READ_REG, reg, 0, &mut b, CONTROL_TIMEOUT)?;
        if n != 2 {
            return Err(UsbError::Other(format!("register read of {n} bytes")).into());
        }
        Ok(u16::from_be_bytes(b))
    }

    /// Write an imager register and verify it by reading it back.
    pub fn write_register(&mut self, reg: u16, value: u16) -> Result<(), BoardError> {
        self.link
            .control_out(REQ_WRITE_REG, reg, 0, &value.to_be_bytes(), CONTROL_TIMEOUT)?;
        let got = self.read_register(reg)?;
        if got != value {
            return Err(BoardError::Verify {
                reg,
                wanted: value,
                got,
            });
        }
        Ok(())
    }

    /// Exposure (µs), frame rate (Hz) and the external-reference mode.
    pub fn configure(
        &mut self,
        exposure_us: u32,
        frame_rate_hz: f64,
        external_reference: bool,
    ) -> Result<(), BoardError> {
        if !(1..=50_000).contains(&exposure_us) {
            return Err(BoardError::OutOfRange {
                what: "exposure",
                value: format!("{exposure_us} us"),
                range: "1..50000 us",
            });
        }
        if !(0.1..=60.0).contains(&frame_rate_hz) || exposure_us as f64 * 1e-6 * frame_rate_hz > 1.0
        {
            return Err(BoardError::OutOfRange {
                what: "frame rate",
                value: format!("{frame_rate_hz} Hz"),
                range: "0.1..60 Hz, and at most 1 / exposure",
            });
        }
        self.write_register(REG_EXPOSURE_US, exposure_us as u16)?;
        self.write_register(
            REG_FRAME_RATE_CENTI_HZ,
            (frame_rate_hz * 100.0).round() as u16,
        )?;
        self.write_register(
            REG_MODULATION,
            if external_reference {
                MODULATION_EXTERNAL
            } else {
                MODULATION_INTERNAL
            },
        )
    }

    pub fn start(&mut self) -> Result<(), BoardError> {
        self.link
            .control_out(REQ_START, 0, 0, &[], CONTROL_TIMEOUT)?;
        Ok(())
    }

    pub fn stop(&mut self) -> Result<(), BoardError> {
        self.link
            .control_out(REQ_STOP, 0, 0, &[], CONTROL_TIMEOUT)?;
        self.assembler = FrameAssembler::new();
        Ok(())
    }

    /// What the assembler rejected so far.
    pub fn stats(&self) -> AssemblerStats {
        self.assembler.stats
    }

    /// The next complete frame, reading bulk transfers for at most `timeout`. Bulk
    /// timeouts inside that window are retried (a stalled transfer); a disconnect ends it.
    pub fn next_frame(&mut self, timeout: Duration) -> Result<RawFrame, BoardError> {
        let deadline = Instant::now() + timeout;
        loop {
            match self
                .link
                .bulk_in(BULK_ENDPOINT, &mut self.buf, BULK_TIMEOUT)
            {
                Ok(n) => {
                    if let Some(f) = self.assembler.push(&self.buf[..n]).into_iter().next() {
                        return Ok(f);
                    }
                }
                Err(UsbError::Timeout) => {}
                Err(e) => return Err(e.into()),
            }
            if Instant::now() >= deadline {
                return Err(BoardError::NoFrame(timeout));
            }
        }
    }
}
