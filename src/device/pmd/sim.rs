//! The thin adapter from [`UsbLink`] to hw-sim's simulated board.

use super::link::{UsbError, UsbLink};
use hw_sim::instruments::pmd_board::{SimBoard, SimUsbError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// A link to a simulated board shared with the test or bench that drives its faults. A
/// panic inside the board (an injected fault) poisons its lock; the board's state is whole
/// between operations, so the link goes on using it.
#[derive(Clone)]
pub struct SimLink(pub Arc<Mutex<SimBoard>>);

fn map(e: SimUsbError) -> UsbError {
    match e {
        SimUsbError::Timeout => UsbError::Timeout,
        SimUsbError::NoDevice => UsbError::Disconnected,
        SimUsbError::Pipe => UsbError::Stall,
        SimUsbError::InvalidParam => UsbError::Other("invalid parameter".into()),
    }
}

impl UsbLink for SimLink {
    fn control_in(
        &mut self,
        request: u8,
        value: u16,
        index: u16,
        buf: &mut [u8],
        _t: Duration,
    ) -> Result<usize, UsbError> {
        self.0
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .control_in(request, value, index, buf)
            .map_err(map)
    }

    fn control_out(
        &mut self,
        request: u8,
        value: u16,
        index: u16,
        data: &[u8],
        _t: Duration,
    ) -> Result<usize, UsbError> {
        self.0
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .control_out(request, value, index, data)
            .map_err(map)
    }

    fn bulk_in(&mut self, endpoint: u8, buf: &mut [u8], _t: Duration) -> Result<usize, UsbError> {
        self.0
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .bulk_in(endpoint, buf)
            .map_err(map)
    }
}
