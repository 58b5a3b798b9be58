//! The UVC firmware variant through V4L2 (feature `v4l2`): the device path around the pure
//! decoder of [`super::uvc`]. Tested only on a bench (`--features hardware-tests`); these
//! machines have no `/dev/video*`.

use super::protocol::RawFrame;
use super::uvc::{decode, row_bytes, UvcError};
use v4l::buffer::Type;
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::Device;

/// Why the V4L2 path failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum V4l2Error {
    #[error("cannot open {path}: {source}; is the board's UVC firmware loaded and the udev rule installed?")]
    Open {
        path: String,
        source: std::io::Error,
    },
    #[error("{path} delivers {width}x{height}; the PMD UVC firmware gives 640x241")]
    Format {
        path: String,
        width: u32,
        height: u32,
    },
    #[error("capture on {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Frame(#[from] UvcError),
}

/// Frames from a V4L2 capture device.
pub struct V4l2Board {
    path: String,
    width: usize,
    rows: usize,
    stream: Stream<'static>,
}

impl V4l2Board {
    /// Open `path` (e.g. /dev/video0) and start streaming with 4 mmap buffers.
    pub fn open(path: &str) -> Result<V4l2Board, V4l2Error> {
        let dev = Device::with_path(path).map_err(|source| V4l2Error::Open {
            path: path.into(),
            source,
        })?;
        let fmt = dev.format().map_err(|source| V4l2Error::Io {
            path: path.into(),
            source,
        })?;
        if fmt.width != 640 || fmt.height != 241 {
            return Err(V4l2Error::Format {
                path: path.into(),
                width: fmt.width,
                height: fmt.height,
            });
        }
        // The stream borrows the device for its lifetime, so the device is leaked: one small
        // allocation per open, and a board is opened a handful of times per run.
        let dev: &'static Device = Box::leak(Box::new(dev));
        let stream =
            Stream::with_buffers(dev, Type::VideoCapture, 4).map_err(|source| V4l2Error::Io {
                path: path.into(),
                source,
            })?;
        Ok(V4l2Board {
            path: path.into(),
            width: fmt.width as usize,
            rows: fmt.height as usize,
            stream,
        })
    }

    /// The next frame, waiting at most `timeout` (a poll on the device).
    pub fn next_frame(&mut self, timeout: std::time::Duration) -> Result<RawFrame, V4l2Error> {
        self.stream.set_timeout(timeout.clamp(
            std::time::Duration::from_millis(1),
            std::time::Duration::from_secs(3600),
        ));
        let (buf, meta) = self.stream.next().map_err(|source| V4l2Error::Io {
            path: self.path.clone(),
            source,
        })?;
        let used = (meta.bytesused as usize)
            .min(buf.len())
            .min(row_bytes(self.width) * self.rows);
        let ts = meta.timestamp.sec as u64 * 1_000_000 + meta.timestamp.usec as u64;
        Ok(decode(
            &buf[..used],
            self.width,
            self.rows,
            meta.sequence,
            ts,
        )?)
    }
}

impl super::camera::Camera for V4l2Board {
    /// The image without the metadata row.
    fn size(&self) -> (usize, usize) {
        (self.width, self.rows - 1)
    }

    /// The UVC firmware runs its own use case (exposure and frame rate are the module's):
    /// nothing to send; the delays and threshold still come from the serial instruments.
    fn configure(
        &mut self,
        exposure_us: u32,
        frame_rate_hz: f64,
    ) -> Result<(), super::driver::BoardError> {
        tracing::debug!(
            exposure_us,
            frame_rate_hz,
            "V4L2: exposure and frame rate are the firmware's use case"
        );
        Ok(())
    }

    fn start(&mut self) -> Result<(), super::driver::BoardError> {
        Ok(())
    }

    fn stop(&mut self) -> Result<(), super::driver::BoardError> {
        Ok(())
    }

    /// The next frame within `timeout`.
    fn next_frame(
        &mut self,
        timeout: std::time::Duration,
    ) -> Result<super::protocol::RawFrame, super::driver::BoardError> {
        V4l2Board::next_frame(self, timeout)
            .map_err(|e| super::driver::BoardError::Capture(e.to_string()))
    }
}
