//! The MPD picosecond delayer (PSD): protocol, driver, errors.
//!
//! Protocol (docs/hardware.md; our choices in docs/psd-protocol.md): commands
//! end in `#`; in echo mode (the unit's power-up default, and what the driver keeps) a
//! reply is `<command>#<value>#`, an error `<command>#ERR<n>#`; CR/LF around replies are
//! tolerated. Every delay set is verified by reading it back, and the delay the unit
//! acknowledged is what the driver returns.

use super::serial::{SerialLine, Transport};
use crate::device::delay::{DelayPs, GRID_PS};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The unit's serial settings (USB virtual COM port).
pub const BAUD: u32 = 115_200;
/// Longest wait for a reply. The unit answers in milliseconds; 300 ms leaves room for a
/// loaded USB stack and still bounds every call.
pub const REPLY_TIMEOUT: Duration = Duration::from_millis(300);
/// Attempts per command when the echo comes back garbled.
pub const ATTEMPTS: usize = 2;

/// One command of the PSD family.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    SetDelay(u32),
    ReadDelay,
    ReadMaxDelay,
    SetEcho(bool),
    SetOutput(bool),
    ReadTemperature,
}

impl Command {
    /// The command as the unit reads it, without `#`.
    pub fn mnemonic(&self) -> String {
        match self {
            Command::SetDelay(ps) => format!("SD{ps}"),
            Command::ReadDelay => "RD".into(),
            Command::ReadMaxDelay => "RMD".into(),
            Command::SetEcho(on) => format!("EM{}", *on as u8),
            Command::SetOutput(on) => format!("EO{}", *on as u8),
            Command::ReadTemperature => "RT".into(),
        }
    }

    /// The bytes sent: the mnemonic, `#`, and a line feed (as the python-microscopy driver).
    pub fn to_bytes(&self) -> Vec<u8> {
        format!("{}#\n", self.mnemonic()).into_bytes()
    }
}

/// What a reply said.
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    Value(String),
    UnitError(u8),
}

/// Why bytes are not a reply to a command.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ParseError {
    /// More bytes are needed.
    Incomplete,
    /// Not a reply to this command: the text, for the log.
    Garbled(String),
}

/// Parse a reply in echo mode to `cmd` from the bytes received so far.
pub fn parse_reply(cmd: &Command, bytes: &[u8]) -> Result<Reply, ParseError> {
    let text = std::str::from_utf8(bytes)
        .map_err(|_| ParseError::Garbled(String::from_utf8_lossy(bytes).into()))?;
    let text = text.trim_start_matches(['\r', '\n']);
    let fields: Vec<&str> = text.split('#').collect();
    if fields.len() < 3 {
        return Err(
            if text
                .bytes()
                .all(|b| b.is_ascii_graphic() || b == b'\r' || b == b'\n')
            {
                ParseError::Incomplete
            } else {
                ParseError::Garbled(text.into())
            },
        );
    }
    let (echo, value) = (fields[0].trim(), fields[1].trim());
    if echo != cmd.mnemonic() {
        return Err(ParseError::Garbled(text.trim_end().into()));
    }
    if let Some(code) = value.strip_prefix("ERR") {
        return code
            .parse::<u8>()
            .map(Reply::UnitError)
            .map_err(|_| ParseError::Garbled(text.trim_end().into()));
    }
    if value.is_empty()
        || !value
            .bytes()
            .all(|b| b.is_ascii_digit() || b == b'.' || b == b'-')
    {
        return Err(ParseError::Garbled(text.trim_end().into()));
    }
    Ok(Reply::Value(value.to_string()))
}

/// What went wrong, by what the caller can do about it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    OutOfRange,
    LocalMode,
    Timeout,
    Garbled,
    Disconnected,
    Refused,
}

/// A delayer error with its message.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PsdError {
    #[error("delay {ps} ps above the unit's maximum {max} ps")]
    AboveMaximum { ps: u32, max: u32 },
    #[error("the delayer refused `{command}` with ERR{code}: {meaning}")]
    Unit {
        command: String,
        code: u8,
        meaning: &'static str,
    },
    #[error("the delayer is in local (front-panel) mode and refused `{0}`; press LOCAL/REMOTE on the unit")]
    LocalMode(String),
    #[error("no reply from the delayer on {path} within {timeout_ms} ms to `{command}`; is it powered and on this port?")]
    Timeout {
        path: String,
        command: String,
        timeout_ms: u128,
    },
    #[error("garbled reply from the delayer to `{command}`: {text:?}")]
    Garbled { command: String, text: String },
    #[error(
        "the delayer on {path} is disconnected ({detail}); plug it back in, the driver reopens it"
    )]
    Disconnected { path: String, detail: String },
    #[error("the delayer held {held} ps after being set to {wanted} ps")]
    Mismatch { wanted: u32, held: u32 },
    #[error("cannot open the delayer on {path}: {detail}")]
    Open { path: String, detail: String },
}

impl PsdError {
    pub fn kind(&self) -> ErrorKind {
        match self {
            PsdError::AboveMaximum { .. } => ErrorKind::OutOfRange,
            PsdError::Unit { code: 3..=10, .. } => ErrorKind::OutOfRange,
            PsdError::Unit { .. } => ErrorKind::Refused,
            PsdError::LocalMode(_) => ErrorKind::LocalMode,
            PsdError::Timeout { .. } => ErrorKind::Timeout,
            PsdError::Garbled { .. } | PsdError::Mismatch { .. } => ErrorKind::Garbled,
            PsdError::Disconnected { .. } | PsdError::Open { .. } => ErrorKind::Disconnected,
        }
    }
}

/// The meaning of the unit's error codes (MPD manual).
pub fn error_meaning(code: u8) -> &'static str {
    match code {
        1 => "unknown command",
        2 => "unit in local mode",
        3 => "divider above 999",
        4 => "divider below 1",
        5 => "trigger level above 2 V",
        6 => "trigger level below -2 V",
        7 => "delay above the maximum",
        8 => "delay below 0",
        9 => "width above 250 ns",
        10 => "width below 1 ns",
        _ => "undocumented error",
    }
}

/// A connected delayer.
pub struct Psd {
    path: PathBuf,
    baud: u32,
    line: Option<Box<dyn Transport>>,
    max_ps: u32,
    timeout: Duration,
}

impl Psd {
    /// Open the delayer on `path`, switch echo on, and read its maximum delay.
    pub fn open(path: &Path, baud: u32) -> Result<Psd, PsdError> {
        let mut psd = Psd {
            path: path.to_owned(),
            baud,
            line: None,
            max_ps: crate::device::delay::DEFAULT_MAX_PS,
            timeout: REPLY_TIMEOUT,
        };
        psd.connect()?;
        Ok(psd)
    }

    /// The maximum delay the unit reported, ps.
    pub fn max_ps(&self) -> u32 {
        self.max_ps
    }

    fn connect(&mut self) -> Result<(), PsdError> {
        let line = SerialLine::open(&self.path, self.baud).map_err(|e| PsdError::Open {
            path: self.path.display().to_string(),
            detail: e.to_string(),
        })?;
        self.line = Some(Box::new(line));
        self.transact(Command::SetEcho(true))?;
        let max = self.transact(Command::ReadMaxDelay)?;
        self.max_ps = max.parse().map_err(|_| PsdError::Garbled {
            command: "RMD".into(),
            text: max,
        })?;
        Ok(())
    }

    /// Send `cmd` and return its value; one retry on a garbled reply; reopen once if the
    /// line was lost.
    fn transact(&mut self, cmd: Command) -> Result<String, PsdError> {
        if self.line.is_none() {
            self.connect()?;
        }
        let mut last = None;
        for _ in 0..ATTEMPTS {
            match self.exchange(cmd) {
                Ok(v) => return Ok(v),
                Err(e @ PsdError::Garbled { .. }) => last = Some(e),
                // A line that went silent may be a stale handle on a replugged adapter
                // (its new tty has the same name): reopen it at the next command.
                Err(e @ (PsdError::Disconnected { .. } | PsdError::Timeout { .. })) => {
                    self.line = None;
                    return Err(e);
                }
                Err(e) => return Err(e),
            }
        }
        Err(last.expect("attempted"))
    }

    /// One command and its reply.
    fn exchange(&mut self, cmd: Command) -> Result<String, PsdError> {
        let path = self.path.display().to_string();
        let timeout = self.timeout;
        let line = self.line.as_mut().expect("connected");
        let lost = |e: std::io::Error| PsdError::Disconnected {
            path: path.clone(),
            detail: e.to_string(),
        };
        let _ = line.clear_input();
        line.write_all(&cmd.to_bytes()).map_err(lost)?;
        let mut got = Vec::new();
        let mut buf = [0u8; 64];
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            match line.read_some(&mut buf, left) {
                Ok(n) => got.extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                    return Err(if got.is_empty() {
                        PsdError::Timeout {
                            path,
                            command: cmd.mnemonic(),
                            timeout_ms: timeout.as_millis(),
                        }
                    } else {
                        PsdError::Garbled {
                            command: cmd.mnemonic(),
                            text: String::from_utf8_lossy(&got).into(),
                        }
                    })
                }
                Err(e) => return Err(lost(e)),
            }
            match parse_reply(&cmd, &got) {
                Ok(Reply::Value(v)) => return Ok(v),
                Ok(Reply::UnitError(2)) => return Err(PsdError::LocalMode(cmd.mnemonic())),
                Ok(Reply::UnitError(code)) => {
                    return Err(PsdError::Unit {
                        command: cmd.mnemonic(),
                        code,
                        meaning: error_meaning(code),
                    })
                }
                Err(ParseError::Incomplete) if got.len() < 128 => continue,
                Err(ParseError::Incomplete) => {
                    return Err(PsdError::Garbled {
                        command: cmd.mnemonic(),
                        text: String::from_utf8_lossy(&got).into(),
                    })
                }
                Err(ParseError::Garbled(text)) => {
                    return Err(PsdError::Garbled {
                        command: cmd.mnemonic(),
                        text,
                    })
                }
            }
        }
    }

    /// The delay the unit holds.
    pub fn delay(&mut self) -> Result<DelayPs, PsdError> {
        let v = self.transact(Command::ReadDelay)?;
        v.parse().map(DelayPs).map_err(|_| PsdError::Garbled {
            command: "RD".into(),
            text: v,
        })
    }

    /// Send a new delay (`SD`) and check its echo, without the read-back.
    pub fn send_delay(&mut self, d: DelayPs) -> Result<(), PsdError> {
        if d.0 > self.max_ps {
            return Err(PsdError::AboveMaximum {
                ps: d.0,
                max: self.max_ps,
            });
        }
        debug_assert_eq!(d.0 % GRID_PS, 0);
        self.transact(Command::SetDelay(d.0)).map(|_| ())
    }

    /// Read the delay back and check that it is `d`: the acknowledgement.
    pub fn acknowledge(&mut self, d: DelayPs) -> Result<DelayPs, PsdError> {
        let held = self.delay()?;
        if held != d {
            return Err(PsdError::Mismatch {
                wanted: d.0,
                held: held.0,
            });
        }
        Ok(held)
    }

    /// Set the delay, verify it by read-back and return what the unit acknowledged.
    pub fn set_delay(&mut self, d: DelayPs) -> Result<DelayPs, PsdError> {
        self.send_delay(d)?;
        self.acknowledge(d)
    }

    /// The unit's temperature, deg C.
    pub fn temperature(&mut self) -> Result<f64, PsdError> {
        let v = self.transact(Command::ReadTemperature)?;
        v.parse().map_err(|_| PsdError::Garbled {
            command: "RT".into(),
            text: v,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_encode_as_the_manual_writes_them() {
        assert_eq!(Command::SetDelay(12_340).to_bytes(), b"SD12340#\n");
        assert_eq!(Command::ReadMaxDelay.to_bytes(), b"RMD#\n");
        assert_eq!(Command::SetEcho(true).to_bytes(), b"EM1#\n");
    }

    #[test]
    fn replies_parse_with_or_without_line_ends() {
        let c = Command::SetDelay(12_340);
        assert_eq!(
            parse_reply(&c, b"SD12340#12340#"),
            Ok(Reply::Value("12340".into()))
        );
        assert_eq!(
            parse_reply(&c, b"\r\nSD12340#12340#\r\n"),
            Ok(Reply::Value("12340".into()))
        );
        assert_eq!(parse_reply(&c, b"SD12340#ERR7#"), Ok(Reply::UnitError(7)));
        assert_eq!(parse_reply(&c, b"SD1234"), Err(ParseError::Incomplete));
        assert_eq!(parse_reply(&c, b"SD12340#12"), Err(ParseError::Incomplete));
        assert!(matches!(
            parse_reply(&c, b"RD#12340#"),
            Err(ParseError::Garbled(_))
        ));
        assert!(matches!(
            parse_reply(&c, b"SD12340#12\x1a40#"),
            Err(ParseError::Garbled(_))
        ));
        assert!(matches!(
            parse_reply(&c, b"SD12340#ERRx#"),
            Err(ParseError::Garbled(_))
        ));
        assert!(matches!(
            parse_reply(&c, &[0xff, 0xfe, b'#', b'#']),
            Err(ParseError::Garbled(_))
        ));
    }

    #[test]
    fn any_bytes_parse_or_fail_without_panic() {
        let mut rng = pptof_base::rng::Rng::new(2);
        let c = Command::ReadDelay;
        for _ in 0..20_000 {
            let n = rng.below(24) as usize;
            let bytes: Vec<u8> = (0..n)
                .map(|_| {
                    [b'R', b'D', b'#', b'1', b'E', 0x0d, rng.below(256) as u8]
                        [rng.below(7) as usize]
                })
                .collect();
            let _ = parse_reply(&c, &bytes);
        }
    }
}
