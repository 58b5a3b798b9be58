//! What the acquisition needs from a camera, whichever transport carries its frames: the
//! vendor USB protocol ([`super::driver::PmdBoard`] over any link) or the UVC firmware
//! through V4L2 (`super::v4l2::V4l2Board`, feature `v4l2`).

use super::driver::{BoardError, PmdBoard};
use super::link::UsbLink;
use super::protocol::RawFrame;
use std::time::Duration;

/// A source of raw frames with exposure control.
pub trait Camera: Send {
    /// Width and height of a frame, pixels.
    fn size(&self) -> (usize, usize);
    /// Exposure (µs) and frame rate (Hz), with the external reference in force.
    fn configure(&mut self, exposure_us: u32, frame_rate_hz: f64) -> Result<(), BoardError>;
    /// Start streaming frames.
    fn start(&mut self) -> Result<(), BoardError>;
    /// Stop streaming (the safe state).
    fn stop(&mut self) -> Result<(), BoardError>;
    /// The next complete frame within `timeout`.
    fn next_frame(&mut self, timeout: Duration) -> Result<RawFrame, BoardError>;
    /// The exposures it takes, µs (inclusive), where it says.
    fn exposure_limits_us(&mut self) -> Option<(u32, u32)> {
        None
    }
}

impl<L: UsbLink> Camera for PmdBoard<L> {
    fn size(&self) -> (usize, usize) {
        (self.info.width, self.info.height)
    }

    fn configure(&mut self, exposure_us: u32, frame_rate_hz: f64) -> Result<(), BoardError> {
        PmdBoard::configure(self, exposure_us, frame_rate_hz, true)
    }

    fn start(&mut self) -> Result<(), BoardError> {
        PmdBoard::start(self)
    }

    fn stop(&mut self) -> Result<(), BoardError> {
        PmdBoard::stop(self)
    }

    fn next_frame(&mut self, timeout: Duration) -> Result<RawFrame, BoardError> {
        PmdBoard::next_frame(self, timeout)
    }
}
