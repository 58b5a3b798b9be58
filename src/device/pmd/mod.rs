//! The PMD IRS2877C evaluation board: its wire format, the USB link seam, the driver, and
//! the two links (rusb for a real board, the simulated board in hw-sim).

pub mod camera;
pub mod driver;
pub mod link;
pub mod protocol;
pub mod sim;
pub mod usb;
pub mod uvc;
#[cfg(feature = "v4l2")]
pub mod v4l2;
