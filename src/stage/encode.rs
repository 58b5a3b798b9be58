//! A depth frame as one socket message (docs/socket-protocol.md): its prelude and JSON
//! header written into a reused buffer, its arrays sent straight from the frame's memory
//! where that already is the wire's little-endian layout.

use super::{DepthOutput, Wanted};
use pptof_protocol::wire::{self, Drops};
use serde::Serialize;

fn extend_f32(out: &mut Vec<u8>, v: &[f32]) {
    match le_bytes(v) {
        Some(b) => out.extend_from_slice(b),
        None => {
            for x in v {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
    }
}

/// `v`'s memory as the wire's little-endian bytes, where it already is that (on
/// little-endian machines); None elsewhere.
fn le_bytes(v: &[f32]) -> Option<&[u8]> {
    // SAFETY: any f32 is four initialised bytes, u8 has alignment 1, and the slice covers
    // exactly `v`'s bytes for `v`'s lifetime.
    cfg!(target_endian = "little")
        .then(|| unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<u8>(), 4 * v.len()) })
}

/// One array of a depth message's payload, borrowed from its frame.
#[derive(Debug, Clone, Copy)]
pub enum PayloadPart<'a> {
    F32(&'a [f32]),
    U8(&'a [u8]),
}

impl<'a> PayloadPart<'a> {
    /// Bytes of the part on the wire.
    pub fn len(&self) -> usize {
        match self {
            PayloadPart::U8(v) => v.len(),
            PayloadPart::F32(v) => 4 * v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The part's bytes on the wire: the frame's own memory on little-endian machines;
    /// elsewhere converted into `scratch` (cleared first).
    pub fn bytes<'b>(&self, scratch: &'b mut Vec<u8>) -> &'b [u8]
    where
        'a: 'b,
    {
        match *self {
            PayloadPart::U8(v) => v,
            PayloadPart::F32(v) => match le_bytes(v) {
                Some(b) => b,
                None => {
                    scratch.clear();
                    extend_f32(scratch, v);
                    scratch
                }
            },
        }
    }
}

/// Where one array sits in a payload, borrowed for encoding (serialises as [`wire::ArrayInfo`]).
#[derive(Serialize)]
struct ArrayRef {
    name: &'static str,
    dtype: &'static str,
    shape: [usize; 2],
    offset: usize,
    bytes: usize,
}

/// The arrays present, as a JSON list, without collecting them.
struct Arrays<'a>(&'a [Option<ArrayRef>; 5]);

impl Serialize for Arrays<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.0.iter().flatten())
    }
}

/// A frame header borrowing the frame's fields (serialises as [`wire::FrameHeader`]), so that
/// encoding into a reused buffer allocates nothing.
#[derive(Serialize)]
struct HeaderRef<'a> {
    sequence: u64,
    timestamp_ns: u64,
    sweep: &'a str,
    delays_ps: &'a [u32],
    board_sequences: [u32; 2],
    width: usize,
    height: usize,
    depth_offset_m: f64,
    drops: Drops,
    raw_completed_ns: u64,
    latency_ms: f64,
    noise: &'static str,
    bench_seconds: f64,
    exposure_board_us: [u64; 2],
    raw_frames_used: u64,
    raw_frames_discarded: u64,
    #[serde(skip_serializing_if = "is_zero")]
    exposure_us: u32,
    #[serde(skip_serializing_if = "Option::is_none")]
    plan: Option<&'a serde_json::Value>,
    #[serde(skip_serializing_if = "Option::is_none")]
    achieved_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    multipath: Option<wire::MultipathCounts>,
    arrays: Arrays<'a>,
}

fn is_zero(v: &u32) -> bool {
    *v == 0
}

impl DepthOutput {
    /// Encode this frame with the `wanted` outputs as one `Kind::Depth` message appended
    /// to `out` (a [`wire::FrameHeader`] and the arrays). An output that was not computed (depth
    /// without geometry) is left out. Once `out` has grown to a frame's size, this
    /// allocates nothing.
    pub fn encode(&self, wanted: &Wanted, client_drops: u64, out: &mut Vec<u8>) {
        for part in self
            .encode_header(wanted, client_drops, out)
            .into_iter()
            .flatten()
        {
            match part {
                PayloadPart::F32(v) => extend_f32(out, v),
                PayloadPart::U8(v) => out.extend_from_slice(v),
            }
        }
    }

    /// The message of [`DepthOutput::encode`] without copying its arrays: its prelude and
    /// header are appended to `out`, and the payload is the returned parts in order,
    /// borrowed from the frame (a server writes them straight from it).
    pub fn encode_header(
        &self,
        wanted: &Wanted,
        client_drops: u64,
        out: &mut Vec<u8>,
    ) -> [Option<PayloadPart<'_>>; 5] {
        let planes: [(&'static str, usize, bool); 5] = [
            ("depth", 4, !self.depth.is_empty()),
            ("path", 4, true),
            ("amplitude", 4, true),
            ("validity", 1, true),
            ("crlb", 4, true),
        ];
        let mut arrays: [Option<ArrayRef>; 5] = Default::default();
        let mut offset = 0;
        for (k, &(name, elem, have)) in planes.iter().enumerate() {
            if wanted[k] && have {
                let bytes = self.width * self.height * elem;
                arrays[k] = Some(ArrayRef {
                    name,
                    dtype: if elem == 1 {
                        wire::DTYPE_U8
                    } else {
                        wire::DTYPE_F32
                    },
                    shape: [self.height, self.width],
                    offset,
                    bytes,
                });
                offset += bytes;
            }
        }
        let header = HeaderRef {
            sequence: self.sequence,
            timestamp_ns: self.timestamp_ns,
            sweep: &self.sweep,
            delays_ps: &self.delays_ps,
            board_sequences: self.board_sequences,
            width: self.width,
            height: self.height,
            depth_offset_m: self.depth_offset_m,
            drops: Drops {
                client: client_drops,
                ..self.drops
            },
            raw_completed_ns: self.completed.map_or(0, |t| {
                super::clock::now_ns().saturating_sub(t.elapsed().as_nanos() as u64)
            }),
            latency_ms: self
                .completed
                .map_or(0.0, |t| t.elapsed().as_secs_f64() * 1e3),
            noise: self.noise.map_or("residual", |n| n.name()),
            bench_seconds: self.bench.seconds(),
            exposure_board_us: [self.bench.first_start_us, self.bench.last_end_us],
            raw_frames_used: self.bench.used,
            raw_frames_discarded: self.bench.discarded(),
            exposure_us: self.bench.exposure_us,
            plan: self.plan.as_deref(),
            achieved_m: self.achieved_m,
            multipath: self
                .multipath
                .map(|[bounded, resolved]| wire::MultipathCounts { bounded, resolved }),
            arrays: Arrays(&arrays),
        };
        // The prelude's lengths are written once the header's is known.
        let start = out.len();
        out.extend_from_slice(&[0u8; wire::PRELUDE_LEN]);
        serde_json::to_writer(&mut *out, &header).expect("headers serialise");
        let header_len = out.len() - start - wire::PRELUDE_LEN;
        let prelude = wire::Prelude {
            kind: wire::Kind::Depth,
            header_len: header_len as u32,
            payload_len: offset as u32,
        };
        out[start..start + wire::PRELUDE_LEN].copy_from_slice(&prelude.to_bytes());
        let mut parts = [None; 5];
        for (k, &(name, _, have)) in planes.iter().enumerate() {
            if wanted[k] && have {
                parts[k] = Some(match name {
                    "depth" => PayloadPart::F32(&self.depth),
                    "path" => PayloadPart::F32(&self.path),
                    "amplitude" => PayloadPart::F32(&self.amplitude),
                    "validity" => PayloadPart::U8(&self.validity),
                    _ => PayloadPart::F32(&self.crlb),
                });
            }
        }
        parts
    }
}
