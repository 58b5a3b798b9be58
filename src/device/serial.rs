//! The serial transport: a byte stream with bounded reads, over `serialport` on a bench and
//! over the same `serialport` on a simulator's pseudo-terminal in tests.

use std::io::{Read, Write};
use std::path::Path;
use std::time::{Duration, Instant};

/// Bytes in, bytes out, reads bounded by a timeout.
pub trait Transport: Send {
    fn write_all(&mut self, bytes: &[u8]) -> std::io::Result<()>;
    /// Read what is available within `timeout`; `ErrorKind::TimedOut` if nothing came.
    fn read_some(&mut self, buf: &mut [u8], timeout: Duration) -> std::io::Result<usize>;
    /// Throw away anything already received.
    fn clear_input(&mut self) -> std::io::Result<()>;
}

/// A serial port opened with `serialport` (8N1, no flow control).
pub struct SerialLine {
    port: Box<dyn serialport::SerialPort>,
}

impl SerialLine {
    /// Open `path` at `baud` bauds.
    pub fn open(path: &Path, baud: u32) -> Result<SerialLine, serialport::Error> {
        let port = serialport::new(path.to_string_lossy(), baud)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            .timeout(Duration::from_millis(50))
            .open()?;
        Ok(SerialLine { port })
    }
}

impl Transport for SerialLine {
    fn write_all(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.port.write_all(bytes)?;
        self.port.flush()
    }

    fn read_some(&mut self, buf: &mut [u8], timeout: Duration) -> std::io::Result<usize> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(std::io::ErrorKind::TimedOut.into());
            }
            self.port
                .set_timeout(left.min(Duration::from_millis(50)))
                .map_err(std::io::Error::other)?;
            match self.port.read(buf) {
                Ok(0) => return Err(std::io::ErrorKind::BrokenPipe.into()),
                Ok(n) => return Ok(n),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                Err(e) => return Err(e),
            }
        }
    }

    fn clear_input(&mut self) -> std::io::Result<()> {
        self.port
            .clear(serialport::ClearBuffer::Input)
            .map_err(std::io::Error::other)
    }
}
