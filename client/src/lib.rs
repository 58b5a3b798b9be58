//! pptof-client: a blocking client of `pptofd`'s socket (docs/socket-protocol.md), for the
//! `pptof` commands, the tests and any Rust program that reads depth frames. It stands on
//! `pptof-protocol` alone, so a client links neither the daemon nor the estimator. Messages that arrive while waiting for a reply (frames, events)
//! are kept, in order, for the next read.

use pptof_protocol::wire::{
    self, Command, Event, FrameHeader, Kind, Message, Reply, Request, WireError,
};
use std::collections::VecDeque;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Why a client call failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ClientError {
    #[error("cannot connect to pptofd at {path}: {detail}. {hint}")]
    Connect {
        path: PathBuf,
        detail: String,
        hint: &'static str,
    },
    #[error("{0}")]
    Wire(#[from] WireError),
    #[error("pptofd refused `{command}`: {message} ({kind})")]
    Refused {
        command: String,
        kind: String,
        message: String,
    },
    #[error("no answer from pptofd within {0:?}")]
    Timeout(Duration),
    #[error("pptofd closed the connection{0}")]
    Closed(&'static str),
}

/// A depth frame as received.
#[derive(Debug, Clone)]
pub struct Frame {
    pub header: FrameHeader,
    pub payload: Vec<u8>,
}

impl Frame {
    /// A float output by name (depth, path, amplitude, crlb), if the frame carries it.
    pub fn f32s(&self, name: &str) -> Result<Option<Vec<f32>>, WireError> {
        match self.header.arrays.iter().find(|a| a.name == name) {
            Some(a) => a.f32s(&self.payload).map(Some),
            None => Ok(None),
        }
    }

    /// The validity codes, if the frame carries them.
    pub fn validity(&self) -> Result<Option<Vec<u8>>, WireError> {
        match self.header.arrays.iter().find(|a| a.name == "validity") {
            Some(a) => a.slice(&self.payload).map(|s| Some(s.to_vec())),
            None => Ok(None),
        }
    }
}

/// Whether `path` is a Unix socket (false for a regular file, a folder, or nothing).
fn is_socket(path: &Path) -> bool {
    use std::os::unix::fs::FileTypeExt;
    std::fs::metadata(path).is_ok_and(|m| m.file_type().is_socket())
}

/// One connection to the daemon.
pub struct Client {
    stream: UnixStream,
    next_id: u64,
    pending: VecDeque<Message>,
    /// Frames this client lost by reading slowly, as the daemon told it.
    pub dropped: u64,
    /// A payload buffer handed back by [`Client::recycle`], for the next message.
    spare: Vec<u8>,
}

impl Client {
    /// Connect, explaining the usual failures.
    pub fn connect(path: &Path) -> Result<Client, ClientError> {
        let stream = UnixStream::connect(path).map_err(|e| {
            let hint = match e.kind() {
                std::io::ErrorKind::NotFound => "Is pptofd running? (`systemctl status pptofd`; or start it with `pptofd --config config/sim.toml` and pass its --socket)",
                std::io::ErrorKind::PermissionDenied => "The socket belongs to group pptof: `sudo usermod -aG pptof $USER`, then log in again (`pptof doctor` checks this)",
                std::io::ErrorKind::ConnectionRefused if !is_socket(path) => "It is not a socket (a regular file or another kind of file): check the path given with --socket or $PPTOF_SOCKET",
                std::io::ErrorKind::ConnectionRefused => "Nobody listens on it: the daemon stopped without removing its socket",
                _ => "`pptof doctor` checks the daemon and its socket",
            };
            ClientError::Connect {
                path: path.to_owned(),
                detail: e.to_string(),
                hint,
            }
        })?;
        Ok(Client {
            stream,
            next_id: 1,
            pending: VecDeque::new(),
            dropped: 0,
            spare: Vec::new(),
        })
    }

    fn read(&mut self, deadline: Option<Instant>) -> Result<Message, ClientError> {
        if let Some(m) = self.pending.pop_front() {
            return Ok(m);
        }
        let left = match deadline {
            Some(d) => {
                let left = d.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    return Err(ClientError::Timeout(Duration::ZERO));
                }
                Some(left)
            }
            None => None,
        };
        self.stream
            .set_read_timeout(left)
            .map_err(WireError::from)?;
        let buf = std::mem::take(&mut self.spare);
        match wire::read_message_into(&mut self.stream, wire::MAX_PAYLOAD, buf) {
            Ok(Some(mut m)) => {
                // A message without payload (a reply, an event) leaves the buffer spare.
                if m.payload.is_empty() {
                    self.spare = std::mem::take(&mut m.payload);
                }
                Ok(m)
            }
            Ok(None) => Err(ClientError::Closed("")),
            Err(WireError::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                Err(ClientError::Timeout(left.unwrap_or_default()))
            }
            Err(e) => Err(e.into()),
        }
    }

    /// Send a command and wait (up to `timeout`) for its reply; returns its result.
    pub fn request(
        &mut self,
        command: Command,
        timeout: Duration,
    ) -> Result<Option<serde_json::Value>, ClientError> {
        let id = self.next_id;
        self.next_id += 1;
        let name = serde_json::to_value(&command)
            .ok()
            .and_then(|v| v.get("cmd").and_then(|c| c.as_str()).map(String::from))
            .unwrap_or_default();
        wire::write_message(
            &mut self.stream,
            Kind::Request,
            &Request { id, command },
            &[],
        )
        .map_err(WireError::from)?;
        let deadline = Instant::now() + timeout;
        let mut kept = VecDeque::new();
        let out = loop {
            let m = match self.read(Some(deadline)) {
                Ok(m) => m,
                Err(ClientError::Timeout(_)) => break Err(ClientError::Timeout(timeout)),
                Err(e) => break Err(e),
            };
            if m.kind == Kind::Reply {
                let r: Reply = m.header_as()?;
                if r.id == id || r.id == 0 {
                    break match (r.ok, r.error) {
                        (true, _) => Ok(r.result),
                        (false, e) => {
                            let e = e.unwrap_or(wire::ErrorBody {
                                kind: "unknown".into(),
                                message: "no reason given".into(),
                            });
                            Err(ClientError::Refused {
                                command: name,
                                kind: e.kind,
                                message: e.message,
                            })
                        }
                    };
                }
            } else {
                kept.push_back(m);
            }
        };
        kept.append(&mut self.pending);
        self.pending = kept;
        out
    }

    /// The next message that is not a reply, within `timeout` (forever if `None`).
    pub fn next_message(&mut self, timeout: Option<Duration>) -> Result<Message, ClientError> {
        let deadline = timeout.map(|t| Instant::now() + t);
        loop {
            let m = match self.read(deadline) {
                Err(ClientError::Timeout(_)) => {
                    return Err(ClientError::Timeout(timeout.unwrap_or_default()))
                }
                r => r?,
            };
            match m.kind {
                Kind::Reply => continue,
                Kind::Event => {
                    match m.header_as::<Event>()? {
                        Event::Dropped { total, .. } => self.dropped = total,
                        Event::ShuttingDown => {
                            return Err(ClientError::Closed(": it is shutting down"))
                        }
                    }
                    return Ok(m);
                }
                _ => return Ok(m),
            }
        }
    }

    /// The next depth frame, skipping events (their drop counts are kept in `dropped`).
    pub fn next_frame(&mut self, timeout: Duration) -> Result<Frame, ClientError> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(ClientError::Timeout(timeout));
            }
            let m = self.next_message(Some(left)).map_err(|e| match e {
                ClientError::Timeout(_) => ClientError::Timeout(timeout),
                e => e,
            })?;
            if m.kind == Kind::Depth {
                let header: FrameHeader = m.header_as()?;
                return Ok(Frame {
                    header,
                    payload: m.payload,
                });
            }
        }
    }

    /// Hand a frame's or a message's payload back (`frame.payload`, `message.payload`)
    /// for the next message to be read into, so a client reading frames or raw sweeps at
    /// rate does not allocate (and fault in) megabytes for each.
    pub fn recycle(&mut self, payload: Vec<u8>) {
        if payload.capacity() > self.spare.capacity() {
            self.spare = payload;
        }
    }

    /// Subscribe to depth outputs (names of `wire::OUTPUTS`) or "raw".
    pub fn subscribe(&mut self, outputs: &[&str]) -> Result<(), ClientError> {
        self.request(
            Command::Subscribe {
                outputs: outputs.iter().map(|s| s.to_string()).collect(),
            },
            Duration::from_secs(5),
        )
        .map(|_| ())
    }

    /// The daemon's status.
    pub fn status(&mut self) -> Result<pptof_protocol::status::Status, ClientError> {
        let v = self
            .request(Command::Status, Duration::from_secs(5))?
            .ok_or(ClientError::Closed(" without a status"))?;
        serde_json::from_value(v).map_err(|e| WireError::Json(e.to_string()).into())
    }

    /// The depth stage's setup (reference, geometry), as a recording stores it.
    pub fn setup(&mut self) -> Result<pptof_protocol::setup::Setup, ClientError> {
        let v = self
            .request(Command::Setup, Duration::from_secs(5))?
            .ok_or(ClientError::Closed(" without a setup"))?;
        serde_json::from_value(v).map_err(|e| WireError::Json(e.to_string()).into())
    }

    /// Write raw bytes (tests of malformed input).
    pub fn stream(&mut self) -> &mut UnixStream {
        &mut self.stream
    }
}
