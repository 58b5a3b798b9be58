//! The Prologix GPIB-USB controller: a serial line carrying GPIB messages.
//!
//! (docs/hardware.md; docs/gpib-protocol.md.) On connecting the driver sends
//! pyvisa-py's init sequence (`++mode 1`, `++auto 0`, `++read_tmo_ms 50`, `++eos 3`,
//! `++eoi 1`, `++eot_enable 0`), sends `++addr N` only when the address changes, escapes CR,
//! LF, ESC and `+` in data with ESC, and reads a reply with `++read eoi` up to its line end,
//! within a bounded timeout.

use super::serial::{SerialLine, Transport};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The controller's nominal baud rate (it is a USB FIFO; the rate is not used).
pub const BAUD: u32 = 115_200;
/// Longest wait for an instrument's reply.
pub const REPLY_TIMEOUT: Duration = Duration::from_millis(500);
/// pyvisa-py's init sequence.
pub const INIT: [&str; 6] = [
    "++mode 1",
    "++auto 0",
    "++read_tmo_ms 50",
    "++eos 3",
    "++eoi 1",
    "++eot_enable 0",
];

/// What went wrong, by what the caller can do about it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    Timeout,
    Disconnected,
    Garbled,
    Instrument,
    OutOfRange,
    Verify,
}

/// A GPIB or generator error.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GpibError {
    #[error("cannot open the GPIB controller on {path}: {detail}")]
    Open { path: String, detail: String },
    #[error("the GPIB controller on {path} is disconnected ({detail}); plug it back in, the driver reopens it")]
    Disconnected { path: String, detail: String },
    #[error("no reply from GPIB address {addr} within {timeout_ms} ms to `{message}`; is the instrument on, and at that address?")]
    Timeout {
        addr: u8,
        message: String,
        timeout_ms: u128,
    },
    #[error("garbled reply from GPIB address {addr} to `{message}`: {text:?}")]
    Garbled {
        addr: u8,
        message: String,
        text: String,
    },
    #[error("the generator reports error {code} ({meaning}) after `{message}`")]
    Instrument {
        code: u8,
        meaning: &'static str,
        message: String,
    },
    #[error("{setting} = {value} is outside the generator's range {range}")]
    OutOfRange {
        setting: &'static str,
        value: String,
        range: &'static str,
    },
    #[error("the generator holds {setting} = {got} after being set to {wanted}")]
    Verify {
        setting: &'static str,
        wanted: String,
        got: String,
    },
}

impl GpibError {
    pub fn kind(&self) -> ErrorKind {
        match self {
            GpibError::Open { .. } | GpibError::Disconnected { .. } => ErrorKind::Disconnected,
            GpibError::Timeout { .. } => ErrorKind::Timeout,
            GpibError::Garbled { .. } => ErrorKind::Garbled,
            GpibError::Instrument { .. } => ErrorKind::Instrument,
            GpibError::OutOfRange { .. } => ErrorKind::OutOfRange,
            GpibError::Verify { .. } => ErrorKind::Verify,
        }
    }
}

/// Quote CR, LF, ESC and `+` with ESC, so data never reads as a line end or a `++` command.
pub fn escape(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(data.len() + 4);
    for &b in data {
        if matches!(b, b'\r' | b'\n' | 27 | b'+') {
            out.push(27);
        }
        out.push(b);
    }
    out
}

/// A connected controller.
pub struct Prologix {
    path: PathBuf,
    baud: u32,
    line: Option<Box<dyn Transport>>,
    addr: Option<u8>,
    pub timeout: Duration,
}

impl Prologix {
    /// Open the controller on `path` and send the init sequence.
    pub fn open(path: &Path, baud: u32) -> Result<Prologix, GpibError> {
        let mut p = Prologix {
            path: path.to_owned(),
            baud,
            line: None,
            addr: None,
            timeout: REPLY_TIMEOUT,
        };
        p.connect()?;
        Ok(p)
    }

    fn connect(&mut self) -> Result<(), GpibError> {
        let line = SerialLine::open(&self.path, self.baud).map_err(|e| GpibError::Open {
            path: self.path.display().to_string(),
            detail: e.to_string(),
        })?;
        self.line = Some(Box::new(line));
        self.addr = None;
        for cmd in INIT {
            self.raw(format!("{cmd}\n").as_bytes())?;
        }
        Ok(())
    }

    fn lost(&mut self, e: std::io::Error) -> GpibError {
        self.line = None;
        GpibError::Disconnected {
            path: self.path.display().to_string(),
            detail: e.to_string(),
        }
    }

    fn raw(&mut self, bytes: &[u8]) -> Result<(), GpibError> {
        if self.line.is_none() {
            self.connect()?;
        }
        let r = self.line.as_mut().expect("connected").write_all(bytes);
        r.map_err(|e| self.lost(e))
    }

    /// Address `addr`, sending `++addr` only when it changes.
    fn select(&mut self, addr: u8) -> Result<(), GpibError> {
        if self.line.is_none() {
            self.connect()?;
        }
        if self.addr != Some(addr) {
            self.raw(format!("++addr {addr}\n").as_bytes())?;
            self.addr = Some(addr);
        }
        Ok(())
    }

    /// Send a message to the instrument at `addr`.
    pub fn write(&mut self, addr: u8, message: &str) -> Result<(), GpibError> {
        self.select(addr)?;
        let mut bytes = escape(message.as_bytes());
        bytes.push(b'\n');
        self.raw(&bytes)
    }

    /// Send a query and read the reply (without its line end).
    pub fn query(&mut self, addr: u8, message: &str) -> Result<String, GpibError> {
        self.write(addr, message)?;
        if let Some(l) = self.line.as_mut() {
            let _ = l.clear_input();
        }
        self.raw(b"++read eoi\n")?;
        let deadline = Instant::now() + self.timeout;
        let mut got = Vec::new();
        let mut buf = [0u8; 128];
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let r = self
                .line
                .as_mut()
                .expect("connected")
                .read_some(&mut buf, left);
            match r {
                Ok(n) => got.extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                    return Err(GpibError::Timeout {
                        addr,
                        message: message.into(),
                        timeout_ms: self.timeout.as_millis(),
                    })
                }
                Err(e) => return Err(self.lost(e)),
            }
            if let Some(end) = got.iter().position(|&b| b == b'\n') {
                let text =
                    String::from_utf8(got[..end].to_vec()).map_err(|_| GpibError::Garbled {
                        addr,
                        message: message.into(),
                        text: String::from_utf8_lossy(&got).into(),
                    })?;
                return Ok(text.trim_end_matches('\r').to_string());
            }
            if got.len() > 4096 {
                return Err(GpibError::Garbled {
                    addr,
                    message: message.into(),
                    text: String::from_utf8_lossy(&got[..64]).into(),
                });
            }
        }
    }

    /// The controller's version string (`++ver`).
    pub fn version(&mut self) -> Result<String, GpibError> {
        if let Some(l) = self.line.as_mut() {
            let _ = l.clear_input();
        }
        self.raw(b"++ver\n")?;
        let deadline = Instant::now() + self.timeout;
        let mut got = Vec::new();
        let mut buf = [0u8; 128];
        while !got.contains(&b'\n') {
            let left = deadline.saturating_duration_since(Instant::now());
            match self
                .line
                .as_mut()
                .expect("connected")
                .read_some(&mut buf, left)
            {
                Ok(n) => got.extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                    return Err(GpibError::Timeout {
                        addr: 0,
                        message: "++ver".into(),
                        timeout_ms: self.timeout.as_millis(),
                    })
                }
                Err(e) => return Err(self.lost(e)),
            }
        }
        Ok(String::from_utf8_lossy(&got).trim().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escaping_quotes_exactly_the_four_bytes() {
        assert_eq!(escape(b"HIL +1.80 V"), b"HIL \x1b+1.80 V");
        assert_eq!(escape(b"a\rb\nc\x1bd"), b"a\x1b\rb\x1b\nc\x1b\x1bd");
        assert_eq!(escape(b"WID 20 NS"), b"WID 20 NS");
    }
}
