//! The USB seam: the few operations the board driver needs (vendor control in/out, bulk
//! in, with timeouts). One implementation over rusb ([`super::usb`]), one over the
//! simulated board ([`super::sim`]).

use std::time::Duration;

/// A USB failure, by what the driver can do about it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum UsbError {
    #[error("timed out")]
    Timeout,
    #[error("the device is gone (unplugged or reset)")]
    Disconnected,
    #[error("the device refused the request (pipe stall)")]
    Stall,
    #[error("permission denied on {0}: install udev/70-pptof.rules, re-trigger udev (sudo udevadm control --reload && sudo udevadm trigger) and re-plug the board, or add yourself to the pptof group")]
    Permission(String),
    #[error("no PMD board found ({0})")]
    NotFound(String),
    #[error("the interface is claimed by another program (is pptofd or Royale running?)")]
    Busy,
    #[error("USB is not available on this machine: {0}")]
    Unavailable(String),
    #[error("USB error: {0}")]
    Other(String),
}

/// Vendor control and bulk transfers on one board.
pub trait UsbLink: Send {
    fn control_in(
        &mut self,
        request: u8,
        value: u16,
        index: u16,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, UsbError>;
    fn control_out(
        &mut self,
        request: u8,
        value: u16,
        index: u16,
        data: &[u8],
        timeout: Duration,
    ) -> Result<usize, UsbError>;
    fn bulk_in(
        &mut self,
        endpoint: u8,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, UsbError>;
}
