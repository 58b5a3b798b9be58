//! The socket protocol between `pptofd` and its clients, version 1 (docs/socket-protocol.md).
//!
//! Every message, in both directions, is one frame:
//!
//! ```text
//! offset size
//!  0      4   magic "PPTF"
//!  4      1   protocol version (1)
//!  5      1   kind (Kind)
//!  6      2   reserved, 0
//!  8      4   header length H, u32 little-endian (<= MAX_HEADER)
//! 12      4   payload length P, u32 little-endian (<= MAX_PAYLOAD; 0 from a client)
//! 16      H   header: one JSON object, UTF-8
//! 16+H    P   payload: the arrays the header lists, little-endian, back to back
//! ```
//!
//! The prelude is fixed so a reader knows how much to read before it parses anything, and
//! rejects garbage and oversized messages before allocating for them.

use serde::{Deserialize, Serialize};
use strict_json::Strict;

mod strict_json;
#[cfg(test)]
mod tests;
use std::io::{Read, Write};

/// The four bytes every message starts with.
pub const MAGIC: [u8; 4] = *b"PPTF";
/// The protocol version this crate speaks.
pub const VERSION: u8 = 1;
/// Bytes of the fixed prelude.
pub const PRELUDE_LEN: usize = 16;
/// Largest JSON header accepted (a sweep file sent with `load_sweep` fits easily).
pub const MAX_HEADER: u32 = 1 << 20;
/// Largest payload accepted from the daemon (a raw 640x240 sweep of M = 64 is 79 MB).
pub const MAX_PAYLOAD: u32 = 256 << 20;

/// What a message is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Kind {
    /// Client -> daemon: a command (`Request`).
    Request = 1,
    /// Daemon -> client: the answer to one request (`Reply`).
    Reply = 2,
    /// Daemon -> client: a depth frame (`FrameHeader` + arrays).
    Depth = 3,
    /// Daemon -> client: something the client should know (`Event`), e.g. frames it lost.
    Event = 4,
    /// Daemon -> client: a raw sweep, for recording (`RawHeader` + arrays).
    Raw = 5,
    /// Daemon -> client: how the depth stage is set up (`Setup`), before the first raw sweep.
    Setup = 6,
}

impl Kind {
    pub fn from_u8(b: u8) -> Option<Kind> {
        Some(match b {
            1 => Kind::Request,
            2 => Kind::Reply,
            3 => Kind::Depth,
            4 => Kind::Event,
            5 => Kind::Raw,
            6 => Kind::Setup,
            _ => return None,
        })
    }
}

/// Why a message was refused.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WireError {
    #[error("connection: {0}")]
    Io(#[from] std::io::Error),
    #[error("not a pptof message (the first bytes are {}, not \"PPTF\")", shown(.0))]
    Magic([u8; 4]),
    #[error("protocol version {0}; this side speaks version {VERSION}")]
    Version(u8),
    #[error("unknown message kind {0}")]
    Kind(u8),
    #[error("reserved bytes 6-7 are {}; they must be 0", shown(.0))]
    Reserved([u8; 2]),
    #[error("{what} of {len} bytes is over the limit of {max} bytes")]
    TooLarge {
        what: &'static str,
        len: u32,
        max: u32,
    },
    #[error("malformed JSON header: {0}")]
    Json(String),
    #[error("array `{name}`: {problem}")]
    Array { name: String, problem: String },
    #[error("a client sends requests (kind 1), not kind {0}")]
    NotARequest(u8),
}

/// Bytes as a reader recognises them: quoted text when every byte is printable ASCII
/// (`"GET "`, an HTTP client on the socket), else 0x-prefixed hex (`0x16 0x03 0x01 0x02`).
fn shown(bytes: &[u8]) -> String {
    if bytes.iter().all(|b| (0x20..0x7f).contains(b)) {
        format!("{:?}", String::from_utf8_lossy(bytes))
    } else {
        let hex: Vec<String> = bytes.iter().map(|b| format!("0x{b:02x}")).collect();
        hex.join(" ")
    }
}

impl WireError {
    pub fn kind(&self) -> &'static str {
        match self {
            WireError::Io(_) => "io",
            WireError::Magic(_) => "magic",
            WireError::Version(_) => "version",
            WireError::Kind(_) => "kind",
            WireError::Reserved(_) => "reserved",
            WireError::TooLarge { .. } => "too_large",
            WireError::Json(_) => "json",
            WireError::Array { .. } => "array",
            WireError::NotARequest(_) => "not_a_request",
        }
    }
}

/// The parsed fixed prelude.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Prelude {
    pub kind: Kind,
    pub header_len: u32,
    pub payload_len: u32,
}

impl Prelude {
    /// Parse and check a prelude against the limits of the reading side.
    pub fn parse(b: &[u8; PRELUDE_LEN], max_payload: u32) -> Result<Prelude, WireError> {
        let magic = [b[0], b[1], b[2], b[3]];
        if magic != MAGIC {
            return Err(WireError::Magic(magic));
        }
        if b[4] != VERSION {
            return Err(WireError::Version(b[4]));
        }
        let kind = Kind::from_u8(b[5]).ok_or(WireError::Kind(b[5]))?;
        if b[6..8] != [0, 0] {
            return Err(WireError::Reserved([b[6], b[7]]));
        }
        let header_len = u32::from_le_bytes([b[8], b[9], b[10], b[11]]);
        let payload_len = u32::from_le_bytes([b[12], b[13], b[14], b[15]]);
        if header_len > MAX_HEADER {
            return Err(WireError::TooLarge {
                what: "header",
                len: header_len,
                max: MAX_HEADER,
            });
        }
        if payload_len > max_payload {
            return Err(WireError::TooLarge {
                what: "payload",
                len: payload_len,
                max: max_payload,
            });
        }
        Ok(Prelude {
            kind,
            header_len,
            payload_len,
        })
    }

    /// A client's prelude: a request (kind 1) without payload. The daemon's sessions and
    /// its refusals both read a request's frame through this and [`Request::from_header`].
    pub fn parse_request(b: &[u8; PRELUDE_LEN]) -> Result<Prelude, WireError> {
        let p = Prelude::parse(b, 0)?;
        if p.kind != Kind::Request {
            return Err(WireError::NotARequest(p.kind as u8));
        }
        Ok(p)
    }

    pub fn to_bytes(self) -> [u8; PRELUDE_LEN] {
        let mut b = [0u8; PRELUDE_LEN];
        b[..4].copy_from_slice(&MAGIC);
        b[4] = VERSION;
        b[5] = self.kind as u8;
        b[8..12].copy_from_slice(&self.header_len.to_le_bytes());
        b[12..16].copy_from_slice(&self.payload_len.to_le_bytes());
        b
    }
}

/// One whole message.
#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    pub kind: Kind,
    pub header: serde_json::Value,
    pub payload: Vec<u8>,
}

impl Message {
    /// Decode the header as `T`.
    pub fn header_as<T: for<'de> Deserialize<'de>>(&self) -> Result<T, WireError> {
        serde_json::from_value(self.header.clone()).map_err(|e| WireError::Json(e.to_string()))
    }
}

/// Append one message to `out`; `payload` is the concatenation of `parts`.
pub fn encode_into(out: &mut Vec<u8>, kind: Kind, header: &[u8], parts: &[&[u8]]) {
    let payload: usize = parts.iter().map(|p| p.len()).sum();
    let prelude = Prelude {
        kind,
        header_len: header.len() as u32,
        payload_len: payload as u32,
    };
    out.reserve(PRELUDE_LEN + header.len() + payload);
    out.extend_from_slice(&prelude.to_bytes());
    out.extend_from_slice(header);
    for p in parts {
        out.extend_from_slice(p);
    }
}

/// One message as bytes.
pub fn encode(kind: Kind, header: &impl Serialize, payload: &[u8]) -> Vec<u8> {
    let h = serde_json::to_vec(header).expect("headers serialise");
    let mut out = Vec::new();
    encode_into(&mut out, kind, &h, &[payload]);
    out
}

/// Write one message.
pub fn write_message(
    w: &mut impl Write,
    kind: Kind,
    header: &impl Serialize,
    payload: &[u8],
) -> std::io::Result<()> {
    w.write_all(&encode(kind, header, payload))?;
    w.flush()
}

/// Parse a header's bytes as one JSON object.
pub fn parse_header(bytes: &[u8]) -> Result<serde_json::Value, WireError> {
    let Strict(v) = serde_json::from_slice(bytes).map_err(|e| WireError::Json(e.to_string()))?;
    if !v.is_object() {
        return Err(WireError::Json("the header is not a JSON object".into()));
    }
    Ok(v)
}

/// Read one message; `Ok(None)` at a clean end of stream before a message began.
pub fn read_message(r: &mut impl Read, max_payload: u32) -> Result<Option<Message>, WireError> {
    read_message_into(r, max_payload, Vec::new())
}

/// [`read_message`] with the payload read into `buf` (its old contents overwritten, its
/// memory reused when large enough), so a reader of frames at rate allocates nothing.
pub fn read_message_into(
    r: &mut impl Read,
    max_payload: u32,
    mut buf: Vec<u8>,
) -> Result<Option<Message>, WireError> {
    let mut pre = [0u8; PRELUDE_LEN];
    let mut got = 0;
    while got < PRELUDE_LEN {
        match r.read(&mut pre[got..]) {
            Ok(0) if got == 0 => return Ok(None),
            Ok(0) => return Err(std::io::Error::from(std::io::ErrorKind::UnexpectedEof).into()),
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e.into()),
        }
    }
    let p = Prelude::parse(&pre, max_payload)?;
    let mut header = vec![0u8; p.header_len as usize];
    r.read_exact(&mut header)?;
    // Resized only when the length differs: bytes kept from the last message are
    // overwritten by the read, so a buffer of the right size is not zeroed again.
    buf.resize(p.payload_len as usize, 0);
    r.read_exact(&mut buf)?;
    Ok(Some(Message {
        kind: p.kind,
        header: parse_header(&header)?,
        payload: buf,
    }))
}

/// Element types of arrays in a payload, numpy's spelling.
pub const DTYPE_F32: &str = "<f4";
pub const DTYPE_U8: &str = "|u1";

/// Where one array sits in a payload.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArrayInfo {
    pub name: String,
    /// numpy dtype string: "<f4" or "|u1".
    pub dtype: String,
    pub shape: Vec<usize>,
    /// Byte offset in the payload.
    pub offset: usize,
    pub bytes: usize,
}

impl ArrayInfo {
    /// The array's bytes in `payload`, checked against its shape and dtype.
    pub fn slice<'a>(&self, payload: &'a [u8]) -> Result<&'a [u8], WireError> {
        let bad = |problem: String| WireError::Array {
            name: self.name.clone(),
            problem,
        };
        let elem = match self.dtype.as_str() {
            DTYPE_F32 => 4,
            DTYPE_U8 => 1,
            d => {
                return Err(bad(format!(
                    "dtype {d:?}; allowed: {DTYPE_F32}, {DTYPE_U8}"
                )))
            }
        };
        let n: usize = self.shape.iter().product();
        if n * elem != self.bytes {
            return Err(bad(format!(
                "{} bytes for shape {:?} of {}",
                self.bytes, self.shape, self.dtype
            )));
        }
        payload
            .get(self.offset..self.offset + self.bytes)
            .ok_or_else(|| bad(format!("bytes {}.. past the payload's end", self.offset)))
    }

    /// The array as f32 values.
    pub fn f32s(&self, payload: &[u8]) -> Result<Vec<f32>, WireError> {
        if self.dtype != DTYPE_F32 {
            return Err(WireError::Array {
                name: self.name.clone(),
                problem: format!("dtype {}, expected {DTYPE_F32}", self.dtype),
            });
        }
        Ok(self
            .slice(payload)?
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }
}

/// The outputs a client can subscribe to.
pub const OUTPUTS: [&str; 5] = ["depth", "path", "amplitude", "validity", "crlb"];

/// Counters of lost frames, as carried in each depth frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Drops {
    /// Frames lost in the board's stream (sequence gaps), since the daemon started.
    pub board: u64,
    /// Sweeps the depth stage could not take (it was behind), since the daemon started.
    pub depth_stage: u64,
    /// Depth frames this client lost because it read too slowly.
    pub client: u64,
}

/// The header of a depth frame (`Kind::Depth`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameHeader {
    /// Depth frames produced by the daemon, counting from 0.
    pub sequence: u64,
    /// When the depth frame was made, ns since the Unix epoch.
    pub timestamp_ns: u64,
    /// The sweep's name.
    pub sweep: String,
    /// The acknowledged delays, ps.
    pub delays_ps: Vec<u32>,
    /// Board sequence numbers of the first and last raw frame used.
    pub board_sequences: [u32; 2],
    pub width: usize,
    pub height: usize,
    /// Depth offset d_o subtracted before the geometry, m.
    pub depth_offset_m: f64,
    pub drops: Drops,
    /// When the sweep's last raw frame arrived, ns since the Unix epoch: a client's
    /// clock minus this is the whole latency from the camera to it.
    pub raw_completed_ns: u64,
    /// Milliseconds from the sweep's last raw frame to this frame's encoding.
    pub latency_ms: f64,
    /// Where the noise level behind the frame's CRLB and detection came from: "model"
    /// (the sensor model from each pixel's A + B) or "residual" (each pixel's fit).
    #[serde(default)]
    pub noise: String,
    /// The sweep's time on the board's clock, s: its first frame's exposure start to its
    /// last frame's exposure end (0 where the board did not say).
    #[serde(default)]
    pub bench_seconds: f64,
    /// The exposure window of the raw frames on the board's clock, µs: the first raw
    /// frame's exposure start and the last one's exposure end ([0, 0] where the board did
    /// not say). Its difference is `bench_seconds`.
    #[serde(default)]
    pub exposure_board_us: [u64; 2],
    /// Raw frames averaged into the sweep.
    #[serde(default)]
    pub raw_frames_used: u64,
    /// Raw frames read and discarded during the sweep (their exposure may have begun
    /// before a delay change was acknowledged).
    #[serde(default)]
    pub raw_frames_discarded: u64,
    /// The exposure of the sweep's raw frames as the board reported it, µs (absent where
    /// it did not: 0).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub exposure_us: u32,
    /// A `scheme = "target"` sweep's plan (as `start` replied), on its frames only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan: Option<serde_json::Value>,
    /// The plan's statistic of |z error| this frame achieves by its own bounds (m): the
    /// quantile over its valid pixels in the range of |N(0, (crlb |dz/dpath|)^2)|.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub achieved_m: Option<f64>,
    /// With `[depth] multipath = "bound"`: the valid pixels the bound met this frame and
    /// those among them whose later return it saw (docs/depth.md, "Multipath").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub multipath: Option<MultipathCounts>,
    pub arrays: Vec<ArrayInfo>,
}

/// A frame's multipath counts ([`FrameHeader::multipath`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct MultipathCounts {
    pub bounded: u64,
    pub resolved: u64,
}

fn is_zero(v: &u32) -> bool {
    *v == 0
}

/// The header of a raw sweep (`Kind::Raw`): arrays `diff` and `sum`, f32 M x H x W.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RawHeader {
    pub sweep: String,
    pub timestamp_ns: u64,
    pub delays_ps: Vec<u32>,
    /// Board sequence numbers captured, per delay.
    pub sequences: Vec<Vec<u32>>,
    pub width: usize,
    pub height: usize,
    pub frames_dropped: u64,
    /// The sweep's time on the board's clock, s: its first frame's exposure start to its
    /// last frame's exposure end (0 where the board did not say).
    #[serde(default)]
    pub bench_seconds: f64,
    /// Raw frames averaged into the sweep.
    #[serde(default)]
    pub raw_frames_used: u64,
    /// Raw frames discarded by a fixed settle count (`settle_frames = N`).
    #[serde(default)]
    pub raw_frames_discarded_settle: u64,
    /// Raw frames discarded because their exposure began before the acknowledgement.
    #[serde(default)]
    pub raw_frames_discarded_late: u64,
    /// The threshold generator's settings in force, as the operator reads them.
    pub threshold: Option<String>,
    pub arrays: Vec<ArrayInfo>,
}

/// A control request from a client (`Kind::Request`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "cmd", rename_all = "snake_case", deny_unknown_fields)]
pub enum Command {
    /// The daemon's state, counters and latencies.
    Status,
    /// Start a sweep by name (default: the one running last, or the config's).
    Start { sweep: Option<String> },
    /// Stop after abandoning the current delay.
    Stop,
    /// Load (or replace) sweeps from a sweeps file's text; `file` names it in errors.
    LoadSweep { toml: String, file: String },
    /// Override the exposure of the running sweep, µs.
    SetExposure { exposure_us: u32 },
    /// Receive depth frames with these outputs (see `OUTPUTS`), or raw sweeps with "raw".
    Subscribe { outputs: Vec<String> },
    /// Stop receiving frames.
    Unsubscribe,
    /// The depth stage's setup: estimator, reference curve, bench geometry.
    Setup,
    /// A calibration measured over a plane (`pptof calibrate --live`): the reference curve
    /// as [lag s, value] rows and the depth offset d_o, m. Written to the config's
    /// `[calibration] reference` and taken by the depth stage without a restart.
    SetReference {
        reference: Vec<[f64; 2]>,
        depth_offset_m: f64,
    },
    /// A noise model measured by photon transfer (`pptof calibrate noise --live`), with a
    /// comment saying how: written to the config's `[sensor] file` and taken by the depth
    /// stage (detection, the CRLB) without a restart.
    SetNoise {
        noise: NoiseModel,
        #[serde(default)]
        comment: String,
    },
}

/// A sensor noise model on the wire (`set_noise`): the four numbers of the daemon's
/// `[sensor]` model, checked by the daemon before it takes them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseModel {
    /// Conversion gain, electrons per DN.
    pub electrons_per_dn: f64,
    /// Read noise of one tap, electrons RMS.
    pub read_noise_e: f64,
    /// A + B with no light, DN.
    pub dark_offset_dn: f64,
    /// Whether the taps are whole DN.
    pub quantized: bool,
}

/// A request: an id chosen by the client, echoed in the reply, and the command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Request {
    pub id: u64,
    #[serde(flatten)]
    pub command: Command,
}

impl Request {
    /// A request's header bytes: its id (0 where it has none, so a refusal can still name
    /// it) and the request, or why the JSON is not one; Err only where the header is not
    /// JSON at all.
    pub fn from_header(bytes: &[u8]) -> Result<(u64, Result<Request, String>), WireError> {
        let value = parse_header(bytes)?;
        let id = value.get("id").and_then(|v| v.as_u64()).unwrap_or(0);
        Ok((id, Request::parse(value)))
    }

    /// Parse a request header strictly: `id`, `cmd` and the command's own fields only.
    pub fn parse(mut v: serde_json::Value) -> Result<Request, String> {
        let obj = v.as_object_mut().ok_or("the header is not a JSON object")?;
        let id = match obj.remove("id") {
            Some(i) => i.as_u64().ok_or("`id` must be an unsigned integer")?,
            None => return Err("missing `id`".into()),
        };
        let cmd = obj
            .get("cmd")
            .and_then(|c| c.as_str())
            .unwrap_or("")
            .to_string();
        let allowed: &[&str] = match cmd.as_str() {
            "start" => &["sweep"],
            "load_sweep" => &["toml", "file"],
            "set_exposure" => &["exposure_us"],
            "set_reference" => &["reference", "depth_offset_m"],
            "set_noise" => &["noise", "comment"],
            "subscribe" => &["outputs"],
            _ => &[],
        };
        if let Some(k) = obj
            .keys()
            .find(|k| *k != "cmd" && !allowed.contains(&k.as_str()))
        {
            return Err(format!(
                "unknown field `{k}` for `{cmd}`; allowed: id, cmd{}",
                allowed.iter().map(|a| format!(", {a}")).collect::<String>()
            ));
        }
        let command = serde_json::from_value(v).map_err(|e| e.to_string())?;
        Ok(Request { id, command })
    }
}

/// The answer to one request (`Kind::Reply`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reply {
    /// The request's id (0 when the request could not be parsed far enough to know it).
    pub id: u64,
    pub ok: bool,
    /// What failed, when `ok` is false.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<ErrorBody>,
    /// The command's result, when it has one (status, the sweeps loaded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub result: Option<serde_json::Value>,
}

/// A refused request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorBody {
    /// bad_message, bad_request, unknown_sweep, invalid_sweep, busy, shutting_down.
    pub kind: String,
    pub message: String,
}

/// Something the daemon tells a client outside a reply (`Kind::Event`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// This client lost `frames` depth frames (or raw sweeps) by reading too slowly.
    Dropped { frames: u64, total: u64 },
    /// The daemon is shutting down; the connection closes after this.
    ShuttingDown,
}
