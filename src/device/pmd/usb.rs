//! The real board over libusb (rusb), with our own `rusb::Context`, never the global one
//! (whose functions panic, and stay poisoned, where the machine has no usbfs and libusb
//! cannot start).

use super::link::{UsbError, UsbLink};
use rusb::UsbContext;
use std::time::Duration;

/// pmd's USB ids (their udev rules; docs/hardware.md).
pub const KNOWN_IDS: [(u16, u16, &str); 5] = [
    (0x1c28, 0xc040, "pmd Module 2877"),
    (0x1c28, 0xc043, "pmd Module 2877A"),
    (0x1c28, 0xc045, "pmd Module 2877A"),
    (0x058b, 0x00a0, "pmd Eval Board"),
    (0x058b, 0x00a7, "pmd UVC C2"),
];
/// The interface the vendor protocol uses.
pub const INTERFACE: u8 = 0;

fn map(e: rusb::Error, what: &str) -> UsbError {
    match e {
        rusb::Error::Timeout => UsbError::Timeout,
        rusb::Error::NoDevice | rusb::Error::Io => UsbError::Disconnected,
        rusb::Error::Pipe => UsbError::Stall,
        rusb::Error::Access => UsbError::Permission(what.to_string()),
        rusb::Error::Busy => UsbError::Busy,
        rusb::Error::NotFound => UsbError::NotFound(what.to_string()),
        other => UsbError::Other(format!("{what}: {other}")),
    }
}

/// A board found on the bus.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FoundBoard {
    pub bus: u8,
    pub address: u8,
    pub vid: u16,
    pub pid: u16,
    pub name: &'static str,
}

impl FoundBoard {
    /// The usbfs node, e.g. /dev/bus/usb/003/007.
    pub fn node(&self) -> String {
        format!("/dev/bus/usb/{:03}/{:03}", self.bus, self.address)
    }
}

/// A libusb context of our own.
pub fn context() -> Result<rusb::Context, UsbError> {
    rusb::Context::new().map_err(|e| UsbError::Unavailable(e.to_string()))
}

/// The PMD boards on the bus with one of `ids` (none is a normal answer).
pub fn list(
    ctx: &rusb::Context,
    ids: &[(u16, u16, &'static str)],
) -> Result<Vec<FoundBoard>, UsbError> {
    let devices = ctx.devices().map_err(|e| map(e, "device list"))?;
    let mut out = Vec::new();
    for d in devices.iter() {
        let Ok(desc) = d.device_descriptor() else {
            continue;
        };
        if let Some(&(vid, pid, name)) = ids
            .iter()
            .find(|i| i.0 == desc.vendor_id() && i.1 == desc.product_id())
        {
            out.push(FoundBoard {
                bus: d.bus_number(),
                address: d.address(),
                vid,
                pid,
                name,
            });
        }
    }
    Ok(out)
}

/// An open board.
pub struct RusbLink {
    handle: rusb::DeviceHandle<rusb::Context>,
}

impl RusbLink {
    /// Open the first board with one of `ids` and claim its interface.
    pub fn open(
        ctx: &rusb::Context,
        ids: &[(u16, u16, &'static str)],
    ) -> Result<RusbLink, UsbError> {
        let found = list(ctx, ids)?;
        let board = found.first().ok_or_else(|| {
            UsbError::NotFound(format!(
                "looked for {}",
                ids.iter()
                    .map(|i| format!("{:04x}:{:04x}", i.0, i.1))
                    .collect::<Vec<_>>()
                    .join(", ")
            ))
        })?;
        let node = board.node();
        let devices = ctx.devices().map_err(|e| map(e, "device list"))?;
        let device = devices
            .iter()
            .find(|d| d.bus_number() == board.bus && d.address() == board.address)
            .ok_or(UsbError::Disconnected)?;
        let handle = device.open().map_err(|e| map(e, &node))?;
        // Not every platform supports detaching; claiming reports the real problem.
        let _ = handle.set_auto_detach_kernel_driver(true);
        handle
            .claim_interface(INTERFACE)
            .map_err(|e| map(e, &node))?;
        Ok(RusbLink { handle })
    }
}

const VENDOR_IN: u8 = 0xC0; // device-to-host | vendor | device
const VENDOR_OUT: u8 = 0x40;

impl UsbLink for RusbLink {
    fn control_in(
        &mut self,
        request: u8,
        value: u16,
        index: u16,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, UsbError> {
        self.handle
            .read_control(VENDOR_IN, request, value, index, buf, timeout)
            .map_err(|e| map(e, "control in"))
    }

    fn control_out(
        &mut self,
        request: u8,
        value: u16,
        index: u16,
        data: &[u8],
        timeout: Duration,
    ) -> Result<usize, UsbError> {
        self.handle
            .write_control(VENDOR_OUT, request, value, index, data, timeout)
            .map_err(|e| map(e, "control out"))
    }

    fn bulk_in(
        &mut self,
        endpoint: u8,
        buf: &mut [u8],
        timeout: Duration,
    ) -> Result<usize, UsbError> {
        self.handle
            .read_bulk(endpoint, buf, timeout)
            .map_err(|e| map(e, "bulk in"))
    }
}
